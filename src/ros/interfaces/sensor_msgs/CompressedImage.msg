# A compressed image.
std_msgs/Header header # acquisition time; frame_id = optical frame of the camera
string format          # "jpeg" or "png" (optionally "<encoding>; <format> compressed ...")
uint8[] data           # compressed image buffer
