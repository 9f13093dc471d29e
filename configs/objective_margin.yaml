# Objective arm (d) of issue 28: the safety margin trained from the first step of the curriculum
# (the observed geometry and the reward use R + 0.02 m; physics and evaluation the true radius).
# Layer it on the training config from the start, not as a fine-tune.
env:
  obs:
    safety_margin: 0.02
