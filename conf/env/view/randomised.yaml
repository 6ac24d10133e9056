# @package env.perception
# Each episode under its own draw of the randomiser: lights, the camera's pose (+-5 mm, up to 2 degrees), cube and
# board colours (src/envs/arm/perception.py, Randomization). docs/perception.md, "Views".
defaults:
  - nominal
  - _self_

randomise: true
