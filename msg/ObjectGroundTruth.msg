# Ground truth of one object instance (BOP scene_gt.json + scene_gt_info.json).
uint32 object_id                      # BOP object id
uint32 instance                       # index in the image's scene_gt list
geometry_msgs/Pose pose               # model -> camera, metres
float64 visib_fract                   # visible fraction of the object's silhouette
vision_msgs/BoundingBox2D bbox_visib  # box of the visible part, pixels
