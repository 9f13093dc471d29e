# Objective arm (a) of issue 28: a contact ends the robot as evaluation counts it (done, no reach
# bonus, terminal; it stays parked as an obstacle). Layer on the training config:
#   rvop-dist launch --config configs/curriculum.yaml --config configs/train_cpu.yaml \
#       --config configs/recipe_cpu.yaml --config configs/objective_contact_ends.yaml
env:
  contact_ends_robot: true
