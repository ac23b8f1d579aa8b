# Published for every object whose pose was rejected or could not be scored: a request to the
# perception stack to estimate this object again (new view, other estimator, closer look).
std_msgs/Header header           # copied from the image
string id                        # id of the input Detection2D
string class_id                  # object name
uint32 object_id                 # BOP object id (0 if unknown)
vision_msgs/BoundingBox2D bbox   # where the object was seen, pixels
bool pose_valid
geometry_msgs/Pose rejected_pose # the pose that was rejected, metres (identity if none)
float64 failure_probability      # NaN when unscored
string reason                    # "predicted_failure" (rotation), "predicted_translation_failure"
                                 # (only the translation detector rejected it), "unstable_track"
                                 # (only the stability gate held it back) or the status of
                                 # an unscored object
