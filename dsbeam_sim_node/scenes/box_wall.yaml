# A block beside the arm at mid-span, turned 45 degrees about y so that one edge points at the
# arm from the +x side, 8 mm from the axis (the straight arm overlaps it by 4 mm): the middle
# gives way while the racks are held and the tip keeps its pose. The box is the obstacle type
# added through the registry (dsbeam_control/kinematics/obstacles.py).
# auto -> statics_rigid (penalty contact).
name: block edge at mid-span
obstacles:
  - {type: box, center: [0.022142136, 0.0, 0.10], size: [0.02, 0.1, 0.02],
     rotation: [0.0, 0.785398163, 0.0]}
contact_stiffness: 100.0
arm_radius: 0.012
racks: rigid
physics: auto
