# What `e2data export lerobot` writes, read back by `e2data convert lerobot --spec e2data_export`.
# The feature conventions are those of e2data/export/lerobot.py (also in each feature's description in the
# dataset's meta/info.json): poses are row-major 4x4 float64 (metres, camera axes OpenCV), K row-major 3x3 at
# the stored size, observation.state = position (3) + rot6d (6) + gripper openness (0 closed, 1 open).
spec_version: 1
ee_pose:
  key: observation.ee_pose            # T_base_ee, row-major 4x4
  format: matrix
gripper:
  key: observation.state
  columns: [9, 10]                    # openness, measured
  open: 1.0
  closed: 0.0
language:
  episode_column: e2data/language     # the store's instructions, kept in the episode table
task:
  episode_column: e2data/task
success:
  episode_column: e2data/success
cameras:
  "*":                                # every observation.images.<camera> of the export
    image: observation.images.{camera}
    mount: auto                       # wrist cameras as recorded in info.json's e2data block
    intrinsics:
      key: observation.cameras.{camera}.intrinsics
      layout: matrix
    extrinsics:
      key: observation.cameras.{camera}.T_base_cam
      format: matrix
      frame: base
ee_pose_cmd:                          # written when every exported episode has them
  key: observation.ee_pose_cmd
  format: matrix
  optional: true
gripper_cmd:
  key: observation.gripper_cmd
  open: 1.0
  closed: 0.0
  optional: true
joints:
  key: observation.joints
  unit: rad
  optional: true
