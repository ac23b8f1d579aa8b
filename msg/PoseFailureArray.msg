# Every object of one image, in the order of the input Detection2DArray.
std_msgs/Header header   # copied from the image (stamp, optical frame)
PoseFailure[] objects
float64 latency_ms       # from receiving the last input of the frame to publishing this message
