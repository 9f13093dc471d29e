# A user scene: four robots swap places around a pillar, in a walled alley.
# Load it with `make_layout("configs/scenes/example.yaml", seed)` or `env.scene: configs/scenes/example.yaml`.
# Format: see rvop_dist/scenes/scene_file.py. World frame, metres, radians; robots are numbered from 0.
name: example-crossing
view: [12, 10]              # optional drawing extent (width, height), centred on the origin
robots:
  - {start: [-4, 0], heading: 0.0, goal: [4, 0]}       # heading optional: default faces the goal
  - {start: [4, 0], goal: [-4, 0]}
  - {start: [0, -3.5], goal: [0, 3.5]}
  - {start: [0, 3.5], heading: 3.1416, goal: [0, -3.5]}
obstacles:
  - {type: cylinder, center: [0, 0], radius: 0.4}
  - {type: polygon, vertices: [[2, 1.5], [3, 1.5], [2.5, 2.4]]}   # convex, counter-clockwise
  - {type: wall, from: [-6, -4.5], to: [6, -4.5]}
  - {type: wall, from: [-6, 4.5], to: [6, 4.5]}
