"""Camera calibration from images and end-effector poses (``e2data calibrate``).

Modules: ``frames`` (which frames), ``sfm`` (pycolmap database, matching and mapping per episode),
``handeye`` (the scale-aware robot-world/hand-eye solve), ``focal`` (focal sweep for unknown intrinsics),
``pnp`` (fixed cameras from end-effector detections), ``pool`` (one fixed camera from the detections of a
group of episodes), ``labels``/``augment``/``detector``/``detector_train`` (the end-effector detector learned
from calibrated stores), ``gates`` (quality checks), ``episode`` (one episode end to end), ``synthetic`` (a
textured MuJoCo scene with known poses for tests).
Heavy dependencies (pycolmap, cv2, mujoco, torch) are imported inside functions.
"""

from .episode import CameraCalibration, EpisodeCalibration, Options, calibrate_episode
from .gates import Gates

__all__ = ["calibrate_episode", "Options", "CameraCalibration", "EpisodeCalibration", "Gates"]
