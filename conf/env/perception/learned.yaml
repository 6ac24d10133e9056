# The learned detector (env.observer=camera env/perception=learned; src/envs/arm/learned.py, docs/perception.md):
# the board encoder that train_perception.py trains, from the board seen from above to each cube's cell.
detector: learned
# Where the camera's pose comes from, through which the frame is seen from above: markers (fitted in every frame from
# the board's four ArUco markers; a frame they do not fit is unreadable) or model (the simulator's, taken once).
board: markers
checkpoint: null        # the best.ckpt of a train_perception.py run, or runs:/<run id>
min_confidence: 0.9     # a cube whose best cell is less likely is reported (ambiguous), not guessed
width: 192              # the frame, pixels (the encoder reads it area-averaged to its own size)
height: 192
looks: 3                # reads per observation, the arm retracted out of view between them; then the episode ends
