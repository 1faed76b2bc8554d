# A camera for `-S data.folder.intrinsics=camera.yaml` (own footage) and `uwdepth predict --intrinsics`.
# The size the values refer to: uwdepth scales them to the frames it reads and trains on.
width: 968
height: 608
# The pinhole camera, in pixels at that size (or a 3x3 `K:` instead of these four).
fx: 1175.3913
fy: 1174.2805
cx: 466.2595
cy: 271.2117
# Optional: OpenCV's distortion coefficients (k1, k2, p1, p2[, k3, ...]); the frames are undistorted
# before anything reads them.
dist: [-0.1328, 0.0980, -0.00473, 0.000713]
# These are FLSea's canyons camera, as its authors published it. For your own, calibrate in the
# water, through the housing's own port: a flat port scales the focal length by about the refractive
# index of water and adds distortion, so a calibration in air does not hold. Film a checkerboard
# underwater and run OpenCV's calibration on those frames
# (https://docs.opencv.org/4.x/dc/dbb/tutorial_py_calibration.html).
