# LeRobot's copies of LIBERO: HuggingFaceVLA/libero (LeRobot v3.0, converted from openpi's
# physical-intelligence/libero, which was built from the OpenVLA-regenerated "modified_libero_rlds").
# Facts this spec relies on, and where they come from:
# - observation.state (8) = robot0_eef_pos (3, metres) + axis-angle of robot0_eef_quat (3, radians)
#   + robot0_gripper_qpos (2 finger joints, metres): openpi examples/libero/convert_libero_data_to_lerobot.py
#   and main.py (`np.concatenate((eef_pos, _quat2axisangle(eef_quat), gripper_qpos))`); the RLDS builder's
#   observation/state = ee_states (6) + gripper_states (2). Positions are in the robosuite world frame at
#   the grip site (LIBERO scripts/create_dataset.py), which is this store's base frame for LIBERO.
# - finger joint 1 runs from about 0.04 m (open) to 0 (closed); joint 2 mirrors it (robosuite's Panda gripper).
# - images: observation.images.image = agentview, observation.images.image2 = robot0_eye_in_hand, 256x256,
#   10 fps. They are the raw render rotated by 180 degrees (`img[::-1, ::-1]`, openpi/OpenVLA); the raw
#   robosuite 1.4 render is the true image flipped vertically, so the stored frame is the true image
#   mirrored left-right (lerobot issue #3830): transform fliplr restores the true image.
# - K: agentview has no fovy in LIBERO's scene files -> MuJoCo's default 45 degrees; the Panda eye-in-hand
#   camera has fovy 75 (robosuite robots/panda/robot.xml). K from fovy at the stored size is exact for the
#   simulator's pinhole.
# - camera poses are not in the dataset: the cameras are stored uncalibrated (identity placeholder) unless
#   --calibration gives agentview.yaml / eye_in_hand.yaml (camera_info with T_base_cam / T_ee_cam), for
#   example from `e2data calibrate` or from LIBERO's scene (agentview at about [0.6586, 0, 1.6] in the world).
# Other copies (IPEC-COMMUNITY/libero_*_lerobot) name the images image / wrist_image: copy this file and
# change the two `image` keys.
spec_version: 1
robot: panda
ee_pose:
  key: observation.state
  columns: [0, 6]
  format: rotvec
gripper:
  key: observation.state
  columns: [6, 7]
  open: 0.04
  closed: 0.0
language:
  from: task
cameras:
  agentview:
    image: observation.images.image
    transform: fliplr
    mount: fixed
    intrinsics:
      fovy_deg: 45
  eye_in_hand:
    image: observation.images.image2
    transform: fliplr
    mount: wrist
    intrinsics:
      fovy_deg: 75
