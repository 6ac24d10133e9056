# The camera observer's detector (env.observer=camera; src/envs/arm/perception.py, docs/perception.md): the cubes
# segmented by colour in the perception camera's frame, each blob's centre mapped to a cell through the camera's
# calibration.
detector: color
# Where the camera's pose comes from: model (the simulator's, taken once when the camera is built) or markers (fitted
# in every frame from the board's four ArUco markers, drawn beside it; a frame they do not fit is unreadable).
board: model
width: 192              # the frame, pixels
height: 192
looks: 3                # reads per observation, the arm retracted out of view between them; then the episode ends
