# BridgeData V2 in RLDS: `bridge_dataset` 1.0.0 (the release of rail-berkeley, read by Octo and OpenVLA as
# "bridge_orig"). WidowX 250 6-DOF arm, Logitech C920 webcams, 5 Hz control.
#
# Facts and their sources:
# * features (steps/observation/image_0..3 JPEG, state (7) float32, action (7) float32,
#   language_instruction; episode_metadata/file_path, episode_id, has_image_0..3, has_language): the
#   dataset's own features.json. Its feature descriptions are template text of an example builder and do
#   not describe the data.
# * state = [x, y, z, roll, pitch, yaw, gripper]: Octo's and OpenVLA's Open-X standardisation read
#   state[:6] as the end-effector pose and state[-1] as the gripper; BridgeData's WidowX controller
#   (bridge_data_robot, widowx_envs) writes xyz in metres in the arm's base frame plus Euler angles from
#   `transformations.euler_from_matrix` with its default axes 'sxyz' (static x-y-z = scipy extrinsic 'xyz').
#   The Euler order is taken from that code, not from a published format description.
# * gripper state: about 1.0 open, falling towards 0 as it closes (seen in the data: every episode starts
#   at ~1.0 with the open command, values drop after the close command); action[6] is the commanded
#   gripper, 1 = open, 0 = close (Octo binarises it with that polarity).
# * rate: 5 Hz (the BridgeData V2 paper; Open-X's dataset table).
# * cameras: no calibration is published (Open-X table: "Has Camera Calibration: False"); image_0 is the
#   main over-the-shoulder view, image_1 and image_2 other fixed views, placed anew in each environment.
#   image_3 (a wrist view in part of the data, a blank placeholder elsewhere) is not converted: which
#   episodes have it cannot be established from has_image_3, which is false everywhere in the test copy.
# * success: the dataset mixes teleoperated demonstrations and scripted or learned rollouts and labels none
#   of them (reward is 0 and is_last is never set in the test copy): unknown.
spec_version: 1
dataset: bridge_dataset
robot: widowx_250
notes: >
  Euler order 'xyz' (extrinsic) from BridgeData's controller code, not from a published format; gripper
  polarity (1 open) from the data and Octo's reading; cameras uncalibrated (none published); success unknown.

timestamps:
  rate_hz: 5

ee_pose:
  key: steps/observation/state[0:6]    # x, y, z (m) + roll, pitch, yaw (rad) in the WidowX base frame
  format: euler
  euler_order: xyz
  position_unit: m
  angle_unit: rad

gripper:
  key: steps/observation/state[6]      # ~1.0 open .. 0 closed
  open: 1
  closed: 0

gripper_cmd:
  key: steps/action[6]                 # commanded: 1 open, 0 close
  open: 1
  closed: 0

language:
  keys: [steps/language_instruction]

success:
  rule: unknown

cameras:
  image_0:
    image: steps/observation/image_0
    mount: fixed
    intrinsics: unknown
    extrinsics: unknown
  image_1:
    image: steps/observation/image_1
    mount: fixed
    intrinsics: unknown
    extrinsics: unknown
  image_2:
    image: steps/observation/image_2
    mount: fixed
    intrinsics: unknown
    extrinsics: unknown
