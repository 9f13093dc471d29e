# Objective arm (a+c) of issue 28: a contact ends the robot (terminal, no reach bonus, parked as an
# obstacle) AND costs one penalty of 300 on that step, in place of the per-step collision terms.
# Why: (a) alone (configs/objective_contact_ends.yaml) taught the policy to crash on L4 (collisions
# 0.11 -> 0.80 per robot in 45 min). Its return-to-go is negative in crossing traffic (q/mean -45 to
# -200: waiting costs -1 per step), so ending it with one -20 collision step beat driving on. The
# crash must cost more than the worst continuation it saves: 300, the L4 arm (c)'s high price.
env:
  contact_ends_robot: true
  reward:
    contact_penalty: 300.0
