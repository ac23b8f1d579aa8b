# A pose with its 6x6 covariance, row-major (x, y, z, rot x, rot y, rot z).
Pose pose
float64[36] covariance
