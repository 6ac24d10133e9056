# Labelled frames of the perception camera (src/envs/arm/frames.py), stored as the board seen from above through the
# camera's true pose, cached under paths.cache_dir keyed by these
# settings. train and val mix nominal, randomised and arm-in-view frames as `source` says; the test splits are
# nominal (n_test), randomised (n_test) and arm over the board (n_arm).
_target_: src.data.frames.FrameDataModule
source:
  _target_: src.envs.arm.frames.FrameSource
  robots: [Panda, Baxter]   # chunks of frames alternate between the robots' scenes
  grid_size: 10
  cell_size: 0.04
  cubes: 2                  # on the table, A, B, ... each its own colour (2 to 5; the swap's 2)
  distractors: 6            # boxes in the cubes' colours off the board, moved about in randomised frames (0 to 12)
  render_size: 192          # the camera observer's frame (env.perception.width and height)
  cell_px: 8                # stored and read as the board seen from above (board_view): pixels per cell
  margin: 1                 # cells of table around the board in that view
  randomized_p: 0.5         # lights, the camera's pose, cube and board colours (FrameRandomizer)
  arm_p: 0.3                # the arm over the board, in one of the poses its controller reached
  lifted_p: 0.1             # one cube out of view, as when the gripper holds it (labelled hidden)
  nudge: 0.004              # m, a cube's offset from its cell's centre
  turn_deg: 45.0            # a cube's yaw
  workers: 2                # rendering processes (the frames do not depend on it)
n_train: 8000
n_val: 1000
n_test: 2000
n_arm: 500
batch_size: 64
eval_batch_size: 500
seed: ${seed}
cache_dir: ${paths.cache_dir}
