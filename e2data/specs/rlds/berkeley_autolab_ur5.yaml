# Berkeley Autolab UR5: `berkeley_autolab_ur5` 0.1.0 (UR5 with a Robotiq gripper; cloth, pick-place, ...).
#
# Facts and their sources:
# * features: the TFDS catalogue page (steps/observation/image and hand_image (480, 640, 3), image_with_depth
#   (480, 640, 1) float32, robot_state (15) float32, natural_language_instruction; steps/action/{world_vector,
#   rotation_delta, gripper_closedness_action, terminate_episode}).
# * robot_state = [joint0..joint5, x, y, z, qx, qy, qz, qw, gripper_is_closed, action_blocked]: the
#   dataset's own README (project site sites.google.com/view/berkeley-ur5, linked from the catalogue) and
#   its data-collection code; "x, y, z, qx, qy, qz, qw: end-effector pose expressed in the robot base
#   frame"; gripper_is_closed binary, 0 = fully open, 1 = fully closed. Units of x, y, z are not stated;
#   metres (what the UR controller reports) are assumed.
# * rate: 5 Hz (Open-X's dataset table).
# * cameras: `image` is the third-person camera, `hand_image` the wrist camera; no calibration published.
# * success: not labelled: unknown.
spec_version: 1
dataset: berkeley_autolab_ur5
robot: ur5_robotiq
notes: >
  Position units not stated (metres assumed); cameras uncalibrated (image fixed, hand_image on the wrist);
  success unknown.

timestamps:
  rate_hz: 5

ee_pose:
  key: steps/observation/robot_state[6:13]   # x, y, z, qx, qy, qz, qw in the robot base frame
  format: quat_xyzw
  position_unit: m

gripper:
  key: steps/observation/robot_state[13]     # gripper_is_closed: 0 open, 1 closed
  open: 0
  closed: 1

joints:
  key: steps/observation/robot_state[0:6]
  unit: rad

language:
  keys: [steps/observation/natural_language_instruction]

success:
  rule: unknown

cameras:
  image:
    image: steps/observation/image
    mount: fixed
    intrinsics: unknown
    extrinsics: unknown
  hand_image:
    image: steps/observation/hand_image
    mount: wrist
    intrinsics: unknown
    extrinsics: unknown
