# Meta information for a camera.
std_msgs/Header header
uint32 height
uint32 width
string distortion_model  # "plumb_bob" (k1, k2, t1, t2, k3), "rational_polynomial", ...
float64[] d              # distortion parameters
float64[9] k             # intrinsic camera matrix, row-major
float64[9] r             # rectification matrix, row-major
float64[12] p            # projection matrix, row-major
uint32 binning_x
uint32 binning_y
RegionOfInterest roi
