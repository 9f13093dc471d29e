# Objective arm (c) of issue 28: a contact is one penalty when it begins (the reward's `contact`
# term), instead of the per-step collision terms. 30 = the reach bonus: a graze costs what an
# arrival earns. Layer it on the training config like configs/objective_contact_ends.yaml.
env:
  reward:
    contact_penalty: 30.0
