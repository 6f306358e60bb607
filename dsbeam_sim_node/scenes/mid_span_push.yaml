# The paper's experiment: racks held, a push at mid-span. auto -> statics_rigid.
# The middle yields; the tip keeps its angle and stays on its mean-angle line.
name: mid-span push
loads:
  - {s: 0.10, force: [1.0, 0.0, 0.0]}    # 1 N towards +x at s = 0.10 m
racks: rigid
physics: auto
