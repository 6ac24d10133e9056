# @package env.perception
# Randomised, six boxes in the cubes' colours standing off the board, moved in each episode, and a third of the
# robot's parts painted in the cubes' colours: a scene made to fool a detector. docs/perception.md, "Views".
defaults:
  - randomised
  - _self_

distractors: 6
robot_paint: 0.3
