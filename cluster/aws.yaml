# `ray up` on AWS: a small head, CPU rollout workers and one GPU learner. See cluster/README.md.
# Only the keys we change are here; Ray fills the rest from ray/autoscaler/aws/defaults.yaml.
# Credentials come from your AWS CLI profile (`aws configure`), never from this file; Ray creates
# the key pair, IAM role and security group on the first `ray up`.
cluster_name: rvop

provider:
  type: aws
  region: us-west-2
  # Terminate (not stop) nodes on `ray down`, so a stopped cluster leaves no EBS bills behind.
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

max_workers: 9                 # 8 rollout nodes + 1 learner node
idle_timeout_minutes: 10

available_node_types:
  head:
    # Driver, checkpoints, metrics and TensorBoard; rollouts go here only when workers are full.
    resources: {}              # CPU count is detected from the instance type
    node_config: &node
      InstanceType: m5.large   # 2 vCPU, 8 GiB
      # No default image: Ray's built-in one (Ubuntu 18.04) is too old for torch 2.13 wheels
      # (glibc < 2.28). Use the current "Deep Learning Base OSS Nvidia Driver GPU AMI
      # (Ubuntu 24.04)" of your region; cluster/README.md step 3 prints its id.
      ImageId: ami-REPLACE-ME  # placeholder: `ray up` fails until it is set
  cpu_worker:
    # Rollout actors, one per vCPU. Spot: a reclaimed node only restarts its rollout actors.
    min_workers: 2
    max_workers: 8
    resources: {}
    node_config:
      <<: *node
      InstanceType: c6i.2xlarge  # 8 vCPU, 16 GiB
      InstanceMarketOptions:
        MarketType: spot         # delete these two lines for on-demand
  gpu_learner:
    # The learner and the replay shards (one placement group); `learner` steers them here.
    min_workers: 1
    max_workers: 1
    resources: {"learner": 1}  # CPU and GPU counts are detected from the instance type
    node_config:
      <<: *node
      InstanceType: g5.xlarge    # 1x A10G 24 GiB, 4 vCPU, 16 GiB; on-demand (holds the learner state)

head_node_type: head

# The repository (from the directory where you run `ray up`, i.e. the repo root) is copied to
# every node, so all nodes run the same code as your checkout.
file_mounts:
  ~/rvop-dist: .
rsync_exclude: [".venv", "runs", "**/__pycache__", "*.egg-info"]

setup_commands:
  # A private venv: the image's Python refuses pip into the system (PEP 668).
  - test -x ~/rvop-env/bin/python || (sudo apt-get update -qq && sudo apt-get install -y -qq python3-venv && python3 -m venv ~/rvop-env)
  # Ray runs commands in an interactive login shell, so this puts `ray`/`rvop-dist` on PATH.
  - grep -q rvop-env/bin/activate ~/.bashrc || echo 'source ~/rvop-env/bin/activate' >> ~/.bashrc
  # torch first, pinned: the CPU wheel on CPU nodes (small, never pulls CUDA), CUDA on the GPU node.
  - if nvidia-smi -L > /dev/null 2>&1; then pip install -q torch==2.13.0; else pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu; fi
  # The package at the Ray version pinned in pyproject.toml (the cluster must match your laptop's Ray).
  - pip install -q "ray[default]==2.60.0" -e ~/rvop-dist

head_setup_commands:
  - pip install -q "boto3>=1.34"  # the autoscaler on the head launches the workers

# Same as Ray's AWS defaults except the dashboard, which stays on localhost (Ray's default
# 0.0.0.0 would expose job submission); reach it with `ray dashboard cluster/aws.yaml`.
head_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --head --port=6379 --object-manager-port=8076 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml
