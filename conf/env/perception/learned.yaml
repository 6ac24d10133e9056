# The learned detector (env.observer=camera env/perception=learned; src/envs/arm/learned.py, docs/perception.md):
# the board encoder that train_perception.py trains, from the perception camera's frame to each cube's cell.
detector: learned
# Boxes in the cubes' colours standing on the table off the board, in view (0 to 12): a scene that can fool a detector.
distractors: 0
checkpoint: null        # the best.ckpt of a train_perception.py run, or runs:/<run id>
min_confidence: 0.9     # a cube whose best cell is less likely is reported (ambiguous), not guessed
width: 192              # the frame, pixels (the encoder reads it area-averaged to its own size)
height: 192
looks: 3                # reads per observation, the arm retracted out of view between them; then the episode ends
