# LeRobot's port of DROID (lerobot/droid_1.0.1), written by lerobot's
# examples/port_datasets/droid_rlds/port_droid.py from the RLDS release. Facts this spec relies on:
# - observation.state.cartesian_position (6) = flange position (metres) + extrinsic 'xyz' Euler angles
#   (radians, scipy `from_euler("xyz")`) in the robot base frame; action.cartesian_position is the commanded
#   pose in the same convention (DROID docs "the-droid-dataset", droid/misc/transformations.py).
# - observation.state.gripper_position (1) is closure, 0 open .. 1 closed (DROID schema); action.gripper_position
#   the commanded one.
# - camera_extrinsics.{exterior_1_left, exterior_2_left, wrist_left} (6) are copied per frame from the
#   episode metadata (extrinsics_*_cam): camera -> base of the left lens, OpenCV axes, [x, y, z] + 'xyz' Euler
#   (droid/calibration/calibration_utils.py, cv2.calibrateHandEye). The wrist value is the pose at the
#   first step; the wrist camera then moves with the hand: T_base_cam(t) = T_base_ee(t) inv(T_base_ee(0))
#   T_base_cam(0) (frame: base_first_step). All-zero extrinsics mean "no calibration": uncalibrated.
# - no intrinsics in the port: DROID's nominal ZED 2 HD720 values (fx = fy = 522.42, cx = 653.96, cy = 358.79
#   at 1280x720; the seed paper's DROID script) scaled to the stored 320x180; pass --calibration with
#   <camera>.yaml files for measured ones (e.g. from the DROID calibration release's intrinsics.json).
# - 15 fps; language_instruction per frame; is_episode_successful = "/success/" in the episode's file_path.
# Camera names follow `e2data convert droid`.
spec_version: 1
robot: franka
ee_pose:
  key: observation.state.cartesian_position
  format: euler
  euler_order: xyz
ee_pose_cmd:
  key: action.cartesian_position
gripper:
  key: observation.state.gripper_position
  open: 0.0
  closed: 1.0
gripper_cmd:
  key: action.gripper_position
  open: 0.0
  closed: 1.0
joints:
  key: observation.state.joint_position
language:
  key: language_instruction
success:
  key: is_episode_successful
cameras:
  exterior_image_1_left:
    image: observation.images.exterior_1_left
    mount: fixed
    intrinsics: {value: [522.42, 653.96, 522.42, 358.79], layout: fx_cx_fy_cy, size: [1280, 720]}
    extrinsics: {key: camera_extrinsics.exterior_1_left, format: euler, euler_order: xyz, frame: base}
  exterior_image_2_left:
    image: observation.images.exterior_2_left
    mount: fixed
    intrinsics: {value: [522.42, 653.96, 522.42, 358.79], layout: fx_cx_fy_cy, size: [1280, 720]}
    extrinsics: {key: camera_extrinsics.exterior_2_left, format: euler, euler_order: xyz, frame: base}
  wrist_image_left:
    image: observation.images.wrist_left
    mount: wrist
    intrinsics: {value: [522.42, 653.96, 522.42, 358.79], layout: fx_cx_fy_cy, size: [1280, 720]}
    extrinsics: {key: camera_extrinsics.wrist_left, format: euler, euler_order: xyz, frame: base_first_step}
