# A post across the arm at z = 0.10 m, 18 mm to its +x side: the middle gives way around it
# while the racks are held and the tip keeps its pose.
# auto -> statics_rigid (penalty contact).
name: obstacle at mid-span
obstacles:
  - {type: cylinder, point: [0.018, 0.0, 0.10], axis: [0.0, 1.0, 0.0], radius: 0.01}
contact_stiffness: 100.0
arm_radius: 0.012
racks: rigid
physics: auto
