# RT-1 data: `fractal20220817_data` 0.1.0 (Google's Everyday Robots mobile manipulators, 3 Hz).
#
# Facts and their sources:
# * features: the TFDS catalogue page of fractal20220817_data (steps/observation/image (256, 320, 3) JPEG,
#   base_pose_tool_reached (7) float32, gripper_closed (1) float32, natural_language_instruction, ...;
#   steps/action/{world_vector, rotation_delta, gripper_closedness_action, terminate_episode,
#   base_displacement_vector, base_displacement_vertical_rotation}).
# * base_pose_tool_reached = tool position (m) + orientation quaternion in the robot base frame, as Octo's
#   and OpenVLA's standardisation read it (state encoding "POS_QUAT"). The quaternion's component order is
#   not stated by the dataset or the RT-1 paper; [qx, qy, qz, qw] is what those readers pass to
#   tensorflow_graphics (which takes x, y, z, w). It cannot be established from public documentation:
#   the spec assumes xyzw and says so in every episode's metadata (spec_notes).
# * gripper_closed: 0 open .. 1 closed (the name; Octo's readers invert it for "1 = open").
# * rate: 3 Hz (the RT-1 paper: the policy runs at 3 Hz on the collected data).
# * camera: the robot's head camera; no intrinsics or extrinsics are published, and the head may move
#   between episodes: uncalibrated, treated as fixed within an episode.
# * success: the catalogue gives no success label: unknown.
spec_version: 1
dataset: fractal20220817_data
robot: google_robot
notes: >
  Quaternion order of base_pose_tool_reached not published (xyzw assumed, as Octo/OpenVLA readers use);
  gripper_closed 1 = closed; head camera uncalibrated; success unknown.

timestamps:
  rate_hz: 3

ee_pose:
  key: steps/observation/base_pose_tool_reached   # [x, y, z, qx, qy, qz, qw] (order assumed, see above)
  format: quat_xyzw
  position_unit: m

gripper:
  key: steps/observation/gripper_closed
  open: 0
  closed: 1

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
