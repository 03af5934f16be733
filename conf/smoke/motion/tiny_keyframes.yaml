# @package _global_
# smoke=tiny for motion=keyframes (conf/smoke/tiny.yaml): 3 keyframes per part (D = 18).
model:
  net:
    motion:
      keyframes: 3
