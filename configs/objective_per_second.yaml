# Objective arm (b) of issue 28: rate-invariant units. Every per-step reward term is scaled by
# control period / 0.1 s, so a second of driving earns the same at 25 Hz as the original's
# 10 Hz (the time penalty is -10 a second, not -25). Layer it on the training config.
env:
  reward:
    per_second: true
