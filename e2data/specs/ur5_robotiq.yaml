# e2data robot spec: UR5 / UR5e (ur_rtde) with a Robotiq 2F gripper, one fixed camera and one wrist camera.
# Use:  e2data convert custom --input <recordings> --spec ur5_robotiq.yaml --out store.zarr
# Copy this file and edit the keys to match your own files; docs/sources/custom.md explains every key.
#
# Expected layout under --input:
#   calibration/front.yaml      camera_info YAML of the fixed camera + T_base_cam (or extrinsics, parent base_link)
#   calibration/wrist.yaml      camera_info YAML of the wrist camera + T_ee_cam (or extrinsics, parent tool0)
#   episode_000000/data.h5      the arrays below, one row per step
#   episode_000000/meta.json    {"language_instruction": "...", "task": "...", "success": true}
spec_version: 1
robot: ur5e_robotiq_2f85

episodes:
  glob: "episode_*"
  data: data.h5
  meta: meta.json

# Frames a calibration file may name as its parent, given as T_base_<frame> = [x, y, z, rx, ry, rz]
# (metres, rotation vector). The UR controller's base (the frame of getActualTCPPose) is rotated 180 degrees
# about z from ROS's base_link (ur_description), so hand-eye results from ROS tools need this frame.
frames:
  base_link: {pose: [0, 0, 0, 0, 0, 3.141592653589793]}

timestamps:
  key: timestamps          # RTDE getTimestamp(), seconds
  unit: s
  start_at_zero: true

ee_pose:
  key: tcp_pose            # getActualTCPPose(): [x, y, z, rx, ry, rz] in the controller base frame
  format: rotvec
  position_unit: m
  angle_unit: rad
  # The TCP offset set on the controller, T_flange_tcp = [x, y, z, rx, ry, rz]. Needed only when a wrist camera
  # is calibrated against the flange (extrinsics.parent_frame: tool0); copy it from the teach pendant.
  # tcp_offset: [0, 0, 0.15, 0, 0, 0]

ee_pose_cmd:
  key: action/tcp_pose     # the servoL / moveL target, same convention as ee_pose

gripper:
  key: gripper_position    # Robotiq position register: 0 = open .. 255 = closed
  open: 0
  closed: 255              # for a normalised 0 open .. 1 closed signal write open: 0, closed: 1

gripper_cmd:
  key: action/gripper
  open: 0
  closed: 255

joints:
  key: joint_positions     # getActualQ(), radians
  unit: rad

language:
  meta_key: language_instruction
task:
  meta_key: task
success:
  meta_key: success

cameras:
  front:
    image: {key: images/front}       # (T, H, W, 3) uint8 RGB in data.h5
    calibration: calibration/front.yaml
    mount: fixed
  wrist:
    image: {key: images/wrist}
    calibration: calibration/wrist.yaml
    mount: wrist

undistort: same_K            # distorted cameras are undistorted onto their calibrated K (or: optimal)
