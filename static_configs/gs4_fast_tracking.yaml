# GS4 with a cheaper tracker: candidate keyframe registrations on every 2nd pixel (refined
# at full resolution with 2 iterations), no loop candidates for 2 keyframes after a loop
# closure, and 2 instead of 3 finest-level iterations per frame. On training seeds 20-27
# (320x240) it took 69 against 111 ms/frame for the default tracker and changed mean /
# median ATE from 2.47 / 0.63 to 2.44 / 0.75 cm. On held-out seeds 1000001 / 1000002 it
# misses the 1.0 cm ATE target (1.04 / 1.05 cm) that the default meets (README, "Tracking").
# Those figures are from session 7, before tracker.loop_skip_linked (default 3 since session 13)
# also applied here; this combination has not been measured.
base: base.yaml
tracker:
  iterations: [10, 5, 2]
  keyframe_scale: 2
  edge_refine_iterations: [2]
  loop_cooldown_keyframes: 2
