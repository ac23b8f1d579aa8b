# A 3D bounding box; center pose and size in metres.
geometry_msgs/Pose center
geometry_msgs/Vector3 size
