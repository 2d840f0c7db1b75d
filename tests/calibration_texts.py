"""Calibration files as text, for the reader tests: one Anipose camera."""

#: An Anipose ``calibration.toml`` of one camera ("a", 640×480, 1 m in front of the origin).
ONE_CAMERA_TOML = (
    '[cam_0]\nname = "a"\nsize = [640, 480]\nmatrix = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]\n'
    "distortions = [0.0, 0.0, 0.0, 0.0, 0.0]\nrotation = [0.0, 0.0, 0.0]\ntranslation = [0.0, 0.0, 1.0]\n"
)
