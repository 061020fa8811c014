"""Looking at stored episodes: rerun recordings (3D, per-camera 2D overlays, plots, text) and cv2 snapshots.

* ``overlay``: where the end-effector and the decoded future targets land in each camera (pixels, OpenCV
  convention: pixel centres at integers), and the cv2 drawing of one step (``--snapshot``).
* ``recording``: builds a rerun recording of an episode (``log_episode``) or a whole store (``log_store``).
* ``masks``: a camera's robot mask as a rerun segmentation image with its labels named (scene, arm, gripper).
* ``blueprint``: the default layouts, so a viewer opens arranged.
* ``paths``: the entity paths, shared by the three and by tests.
* ``screenshot``: the viewer executable, and a headless rerun viewer for screenshots and view error reports.

rerun is imported only by ``recording``, ``masks`` and ``blueprint``; ``overlay`` needs numpy and cv2 only.
"""
