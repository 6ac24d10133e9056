# @package env.perception
# Randomised, and six boxes in the cubes' colours standing off the board, moved in each episode: a scene made to fool
# a detector. docs/perception.md, "Views".
defaults:
  - randomised
  - _self_

distractors: 6
