# Free space: no loads, no contacts, no gravity. auto -> kinematic (the unloaded shape).
name: free space
planar: false
physics: auto
