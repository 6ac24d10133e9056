# @package env.perception
# What the perception camera sees (env.observer=camera; docs/perception.md, "Views"): the scene as built.
# Every episode draws its own setting of the randomiser (lights, the camera's pose, cube and board colours) when
# randomise is true, from a stream of its own.
randomise: false
# Boxes in the cubes' colours standing on the table off the board, in view (0 to 12): a scene that can fool a detector.
distractors: 0
# The share of the robot's visual parts the randomiser paints in the cubes' colours, each in each episode (0 to 1;
# needs randomise): the robot's own coloured parts in view.
robot_paint: 0.0
