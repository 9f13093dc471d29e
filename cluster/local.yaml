# `ray up` for machines you already have (on-premise). See cluster/README.md.
# Only the keys we change are here; Ray fills the rest from ray/autoscaler/local/defaults.yaml.
# Requirements on every machine: Ubuntu-like Linux, python3.11 (or newer) with venv, rsync,
# and password-less SSH from your laptop as `ssh_user`.
cluster_name: rvop

provider:
  type: local
  # Placeholders (TEST-NET addresses): replace with your machines' addresses.
  head_ip: 198.51.100.10     # runs the driver, TensorBoard and the run directory
  worker_ips:                # rollout actors; a machine with an NVIDIA GPU also advertises `learner`
    - 198.51.100.11
    - 198.51.100.12

auth:
  ssh_user: ubuntu           # placeholder: your login on the machines
  # Key from your SSH agent or ~/.ssh by default; name one if needed (never commit a key):
  # ssh_private_key: ~/.ssh/id_ed25519

# The repository (from the directory where you run `ray up`, i.e. the repo root) is copied to
# every node, so all nodes run the same code as your checkout.
file_mounts:
  ~/rvop-dist: .
rsync_exclude: [".venv", "runs", "**/__pycache__", "*.egg-info"]

setup_commands:
  # A private venv: system Pythons are often too old (<3.11) or refuse pip (PEP 668).
  - test -x ~/rvop-env/bin/python || $(command -v python3.11 || command -v python3) -m venv ~/rvop-env
  # Ray runs commands in an interactive login shell, so this puts `ray`/`rvop-dist` on PATH.
  - grep -q rvop-env/bin/activate ~/.bashrc || echo 'source ~/rvop-env/bin/activate' >> ~/.bashrc
  # torch first, pinned: the CPU wheel on machines without a GPU (small, never pulls CUDA).
  - if nvidia-smi -L > /dev/null 2>&1; then pip install -q torch==2.13.0; else pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu; fi
  # The package at the Ray version pinned in pyproject.toml (the cluster must match your laptop's Ray).
  - pip install -q "ray[default]==2.60.0" -e ~/rvop-dist

# The dashboard listens on localhost only; reach it with `ray dashboard cluster/local.yaml`.
# A GPU machine advertises the custom `learner` resource, so the learner is placed there.
head_start_ray_commands:
  - ray stop
  - >-
    if nvidia-smi -L > /dev/null 2>&1; then LEARNER='--resources={"learner":1}'; fi;
    ulimit -n 65536; ray start --head --port=6379 --dashboard-host=127.0.0.1
    --autoscaling-config=~/ray_bootstrap_config.yaml $LEARNER
worker_start_ray_commands:
  - ray stop
  - >-
    if nvidia-smi -L > /dev/null 2>&1; then LEARNER='--resources={"learner":1}'; fi;
    ulimit -n 65536; ray start --address=$RAY_HEAD_IP:6379 $LEARNER
