# A transform from frame header.frame_id (parent) to child_frame_id, at header.stamp.
std_msgs/Header header
string child_frame_id
Transform transform
