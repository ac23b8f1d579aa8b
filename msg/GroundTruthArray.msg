# Ground truth of one image, so that a bag alone is enough to evaluate a replay.
std_msgs/Header header        # the image's header (same stamp)
uint32 scene_id               # BOP scene id
uint32 im_id                  # BOP image id
ObjectGroundTruth[] objects
