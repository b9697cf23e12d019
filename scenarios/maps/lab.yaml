# lab: the bundled example map_server map (8 m x 6 m at 5 cm): outer walls, a partition
# with a 1 m gap, a bench, a pillar and a desk. Written by swarm.mission.occupancy.write_map.
image: lab.pgm
mode: trinary
resolution: 0.05
origin: [-1.0, -0.5, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
