# The failure detector's verdict on one object's pose: one per input vision_msgs/Detection2D.
# Poses map model -> camera, in metres, in the camera optical frame of the enclosing header.
# A grasp planner grasps only ACCEPTED objects; REJECTED and UNSCORED ones need a new estimate.

uint8 ACCEPTED=0   # failure probability below the threshold: trust the pose
uint8 REJECTED=1   # predicted failure: rotation error likely above tau_deg
uint8 UNSCORED=2   # could not be scored (see status and reason): do not trust the pose

string id                       # id of the input Detection2D
string class_id                 # object name of the model card ("" if unknown)
uint32 object_id                # BOP object id (0 if unknown)
vision_msgs/BoundingBox2D bbox  # the input box, pixels
bool pose_valid                 # false when no pose could be estimated
geometry_msgs/Pose pose         # PnP pose, metres (identity when pose_valid is false)
float64 failure_probability     # calibrated P(rotation error > tau_deg); NaN when unscored
float64 threshold               # decision threshold t* of the object's detector; NaN when none
float64 tau_deg                 # tau of the detector, degrees
uint8 verdict                   # ACCEPTED, REJECTED or UNSCORED
string status                   # "ok" or the reason: no_detector, too_few_keypoints, pnp_failed, ...
string reason                   # human-readable detail of a non-ok status ("" when ok)
uint32 keypoints_used           # keypoints above the confidence threshold given to PnP
uint32 inliers                  # PnP inliers among them

# Translation failures (objects whose detectors include a translation detector, else NaN).
# With gate_translation the verdict is ACCEPTED only when both detectors accept.
float64 translation_failure_probability  # P(translation error > share of the diameter)
float64 translation_threshold            # that detector's decision threshold
# Repair (parameter repair): when repaired is true, pose, failure_probability and inliers are
# the repair's and the flagged PnP pose is kept here; otherwise these equal pose and
# failure_probability.
bool repaired
geometry_msgs/Pose original_pose         # PnP pose on all keypoints used, metres
float64 original_failure_probability     # its P(rotation error > tau_deg); NaN when unscored
# Tracking (parameter fixed_frame): the object's track of a static object in the fixed frame.
uint32 track_id                          # 0 when the pose was not tracked
bool consensus_valid                     # the track had a consensus of its earlier frames
geometry_msgs/Pose consensus_pose        # that consensus in this image's camera frame, metres
float64 consensus_rotation_deg           # rotation from pose to it, up to symmetry; NaN without one
float64 consensus_translation_m          # translation from pose to it, metres; NaN without one
float64 track_agreement                  # share of the track's earlier frames that agree with it
bool temporal_detector                   # failure_probability, threshold: the temporal detector's
float64 single_frame_failure_probability # the single-frame detector's; = failure_probability otherwise
bool held_by_stability_gate              # accepted by the detector, held back by stability_gate
