uint32 x_offset  # leftmost pixel of the ROI
uint32 y_offset  # topmost pixel of the ROI
uint32 height
uint32 width
bool do_rectify
