# The transform between two frames: translation (m) and rotation.
Vector3 translation
Quaternion rotation
