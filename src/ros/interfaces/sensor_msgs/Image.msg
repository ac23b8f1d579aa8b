# An uncompressed image; (0, 0) is at the top-left corner of the image.
std_msgs/Header header # acquisition time; frame_id = optical frame of the camera
uint32 height          # rows
uint32 width           # columns
string encoding        # pixel encoding: rgb8, bgr8, mono8, ...
uint8 is_bigendian
uint32 step            # full row length in bytes
uint8[] data           # actual matrix data, size is (step * rows)
