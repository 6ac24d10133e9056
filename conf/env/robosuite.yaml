# The swap-cubes task on a simulated arm (src/envs/arm/), driven by the same planner and rollout loop.
# Geometry choices and their measurements: docs/arm.md.
defaults:
  - perception: color   # env.observer=camera's detector (env/perception/)
  - view: nominal       # what the perception camera sees: nominal, randomised, cluttered (env/view/)
  - _self_

_target_: src.envs.arm.env.ArmEnv
robot: Panda            # Panda, Baxter (the paper's), UR5e, Kinova3, Sawyer swap (docs/arm.md); IIWA, Jaco do not
gripper: default        # default: the robot's tested gripper (PandaGripper on UR5e and Kinova3)
controller: BASIC       # robosuite 1.5 composite controller; the arm part is OSC_POSE
control_freq: 20
horizon: 100000         # primitives carry their own step budgets
grid_size: null         # null: the checkpoint's grid size
cell_size: 0.04         # m; 3 cm cubes on 4 cm cells keep neighbours apart
grid_origin: null       # world (x, y) of cell (0, 0); null centres the grid in the arm's reach
camera: boardview       # frames the drawn board and the gripper (frontview: robosuite's own)
# Where the planner's cube cells come from: state (the simulator's) or camera (the perception camera's frames,
# read by env.perception's detector; the robot's gripper from its joints). docs/perception.md.
observer: state
render_device: null     # the GPU index that renders offscreen frames (robosuite's render_gpu_device_id); null: its default
# Offscreen mp4 + final PNG of episodes of `policy` (MUJOCO_GL=egl or osmesa): `episodes` N films the first N (0:
# none), a list [21] the episodes of those indices.
video:
  episodes: 0
  policy: lstm
  width: 640
  height: 480
  every: 2              # record every n-th control step
