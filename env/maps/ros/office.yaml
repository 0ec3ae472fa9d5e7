# An example SLAM map in ROS map_server's format (as map_saver writes it).
image: office.pgm
mode: trinary
resolution: 0.05
origin: [-1.0, -2.0, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
