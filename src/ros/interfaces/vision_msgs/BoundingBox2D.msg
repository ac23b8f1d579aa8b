# A 2D bounding box; center and size in pixels.
vision_msgs/Pose2D center
float64 size_x
float64 size_y
