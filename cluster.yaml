# A Ray cluster on AWS for the paper-scale study (9,600 trials). From the repository root:
#
#   ray up cluster.yaml                  # the head; workers come and go with the queue
#   ray dashboard cluster.yaml           # forwards the head's dashboard to localhost:8265
#   ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
#       python jobs/sweep.py --study paper --out s3://BUCKET/paper
#   ray down cluster.yaml
#
# --out must be storage that every node sees (s3://..., or /mnt/shared/..., the EFS file system
# every node mounts below): each trial writes its dataset row from the worker that ran it, and
# the autoscaler terminates idle workers with their disks. The sweep checks this before it trains
# (a marker every node must read back) and refuses a folder some node cannot see.
# Resubmitting the same job on the same --out resumes the study (see jobs/sweep.py).
#
# Before the first `ray up`: replace 000000000000 below with your AWS account id (in every node
# type's IamInstanceProfile) and fs-00000000000000000 with your EFS file system (its mount targets
# admitting NFS, port 2049, from the nodes' security group: docs/cluster.md, step 3), and build
# and push the images this file names, from the commit of their tag (the image holds the locked dependencies; jobs bring the code with --working-dir):
#
#   git checkout 30848c109e4b
#   docker build -f docker/Dockerfile -t ghcr.io/shaprl/shaprl-ray:git-30848c109e4b .
#   docker build -f docker/Dockerfile --build-arg TORCH=cu126 -t ghcr.io/shaprl/shaprl-ray:git-30848c109e4b-cu126 .
#   docker push ghcr.io/shaprl/shaprl-ray:git-30848c109e4b
#   docker push ghcr.io/shaprl/shaprl-ray:git-30848c109e4b-cu126
#
# The tag is the last commit that changed the image's inputs (docker/Dockerfile, requirements/):
# a new lock means new images, built from that commit, and its hash here (a test checks it).
# Ray's token authentication: see auth_mode below.
cluster_name: shaprl-ray

# Who can reach what. A Ray cluster runs any job or driver that reaches it, so it has two locks:
# - Ray's token: `ray up` ships this machine's token (RAY_AUTH_TOKEN, the file RAY_AUTH_TOKEN_PATH
#   names, or ~/.ray/auth_token, which it makes if none exists) to ~/.ray/auth_token on the head,
#   which passes it to every worker, and sets RAY_AUTH_MODE to auth_mode in every node's start
#   commands. `ray job submit` and the dashboard's login page need the same token (see the README).
# - The network: the security group `ray up` creates (ray-autoscaler-shaprl-ray; no node type
#   names SecurityGroupIds) admits TCP 22 (ssh) from 0.0.0.0/0 and all traffic between the
#   cluster's own nodes, nothing else: the GCS (6379), the dashboard and job server (8265), the
#   job agents, the Ray Client server (10001) and the object managers (8076) are unreachable from
#   outside. The dashboard listens on the head's loopback only (head_start_ray_commands), so even
#   a rule opened later does not expose it; `ray dashboard cluster.yaml` reaches it through ssh.
#   `ray up` authorizes these rules only on a group it finds without any: an existing group of
#   that name keeps whatever rules someone gave it.
auth_mode: token

# 20 workers x 16 CPUs = 320 trials at once: the paper's 9,600 trials in 30 rounds.
max_workers: 20
upscaling_speed: 1.0
# Workers idle this long are terminated. A sweep runs the paper's 9,600 trials as one Tuner run,
# longest first, so workers stay busy until the queue is empty and the tail is short trials.
idle_timeout_minutes: 5

provider:
  type: aws
  region: us-west-2
  # Several zones: spot capacity for c7i runs out per zone.
  availability_zone: us-west-2a,us-west-2b,us-west-2c
  # Terminate rather than stop idle workers: spot instances cannot be stopped, and a stopped
  # node keeps paying for its disk.
  cache_stopped_nodes: false

auth:
  # The default AMI (Ray's AWS Deep Learning AMI, chosen because node_config names no ImageId)
  # is Ubuntu with Docker installed.
  ssh_user: ubuntu

# Every setup and start command runs inside this container, on every node, so head and workers
# have the same Python, torch, MuJoCo, PyBullet and Ray as the image's tests.
docker:
  # The image that docker/Dockerfile builds, tagged with the commit it was built from: a tag
  # nobody moves, so a worker launched on the study's last day runs what its first day ran.
  image: ghcr.io/shaprl/shaprl-ray:git-30848c109e4b
  container_name: shaprl_ray
  # The tag never moves: a node pulls it once, when it does not have it.
  pull_before_run: false
  run_options:
    # The image's ENTRYPOINT is `shaprl`; the launcher starts the container as `docker run
    # ... IMAGE bash`, which must run bash, not `shaprl bash`.
    - --entrypoint=""
    # The shared file system (initialization_commands) at the same path inside the container.
    - -v /mnt/shared:/mnt/shared
  # Each container's own image, which every row it writes records (its `image` column; a test
  # keeps these equal to the images above and below). A node type's worker_run_options replace
  # these (the GPU workers' image).
  head_run_options:
    - --env=SHAPRL_IMAGE=ghcr.io/shaprl/shaprl-ray:git-30848c109e4b
  worker_run_options:
    - --env=SHAPRL_IMAGE=ghcr.io/shaprl/shaprl-ray:git-30848c109e4b

# On every host, before its container starts: the EFS file system at /mnt/shared, writable by the
# image's user (uid 1000), for study folders, analyses and validations that are not on S3.
initialization_commands:
  - >-
    dpkg -s nfs-common >/dev/null 2>&1 || (sudo apt-get update -qq && sudo apt-get install -y -qq nfs-common)
  - >-
    sudo mkdir -p /mnt/shared && (mountpoint -q /mnt/shared || sudo mount -t nfs4
    -o nfsvers=4.1,rsize=1048576,wsize=1048576,hard,timeo=600,retrans=2,noresvport
    fs-00000000000000000.efs.us-west-2.amazonaws.com:/ /mnt/shared) && sudo chown 1000:1000 /mnt/shared

available_node_types:
  head:
    # No CPUs for trials: the head runs the GCS, the dashboard, the autoscaler and the job's
    # Tune driver, which tracks every trial. Work goes to the workers.
    resources: {"CPU": 0}
    node_config:
      InstanceType: m7i.2xlarge  # 8 vCPUs, 32 GiB: room for the driver of 9,600 trials
      # Ray gives the head this profile (EC2 to launch workers, S3 for results) when it makes
      # it; naming it here lets the head's autoscaler pass it on to workers (the role then needs
      # iam:PassRole on itself).
      IamInstanceProfile:
        Arn: arn:aws:iam::000000000000:instance-profile/ray-autoscaler-v1
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            # The default AMI's own snapshot (Ray's Deep Learning AMI) is larger than 100 GB; Ray's
            # AWS defaults give 256. Room for the images, Ray's logs and spilled objects.
            VolumeSize: 256
  cpu_worker:
    min_workers: 0  # nothing runs while no job does
    max_workers: 20
    # One trial per CPU (a study's default resources); set explicitly because Ray can only
    # detect an instance type's CPUs with AWS credentials at hand.
    resources: {"CPU": 16}
    node_config:
      InstanceType: c7i.4xlarge  # 16 vCPUs, 32 GiB; trials are CPU-bound and small
      # Spot: an interrupted node loses only its running trials; Tune retries them
      # (the study's `retries`) and a resubmitted job trains whatever still has no row.
      InstanceMarketOptions:
        MarketType: spot
      # Workers get no instance profile by default, so without this they cannot write rows
      # to S3.
      IamInstanceProfile:
        Arn: arn:aws:iam::000000000000:instance-profile/ray-autoscaler-v1
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 256
  gpu_worker:
    # For studies with resources.gpu > 0 (the sweep checks up front that torch sees CUDA on one).
    # For CPU-only trials the autoscaler prefers cpu_worker (Ray's AUTOSCALER_CONSERVE_GPU_NODES)
    # and launches this type only once cpu_worker is at its max_workers.
    min_workers: 0
    max_workers: 4
    resources: {"CPU": 8, "GPU": 1}
    node_config:
      InstanceType: g5.2xlarge  # 8 vCPUs, 32 GiB, one NVIDIA A10G (24 GB)
      InstanceMarketOptions:
        MarketType: spot
      IamInstanceProfile:
        Arn: arn:aws:iam::000000000000:instance-profile/ray-autoscaler-v1
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 256
    docker:
      # The same Dockerfile built with CUDA's torch (TORCH=cu126, see the top of this file). The
      # default AMI has NVIDIA's driver and container toolkit; the launcher then adds
      # --runtime=nvidia by itself.
      worker_image: ghcr.io/shaprl/shaprl-ray:git-30848c109e4b-cu126
      worker_run_options:
        - --env=SHAPRL_IMAGE=ghcr.io/shaprl/shaprl-ray:git-30848c109e4b-cu126

head_node_type: head

# The checkout you run `ray up` from, mounted over the image's copy of the project (the image
# installs it editable at ~/shaprl-ray), so `ray exec cluster.yaml 'shaprl ...'` runs your code.
# Jobs bring their own copy with --working-dir; dependencies always come from the image.
file_mounts:
  "~/shaprl-ray": "."
rsync_exclude:
  - .venv
  - runs
  - .git
  - "**/__pycache__"
  - "*.egg-info"
  - .pytest_cache

# The image has the project installed; this installs it the way the Makefile does when it is
# missing, e.g. on an image other than the project's: from the lock, with PyTorch's CPU build
# first (PyPI's Linux torch is the CUDA build).
setup_commands:
  - >-
    python -c "import shaprl_ray, ray" 2>/dev/null ||
    (cd ~/shaprl-ray &&
    python -m pip install -q -c requirements/lock-dev.txt --extra-index-url https://download.pytorch.org/whl/cpu
    'torch==2.13.0+cpu' &&
    python -m pip install -q -c requirements/lock-dev.txt -e '.[dev,jax,contrib]')
# The autoscaler on the head drives EC2 through boto3, which the project does not depend on.
head_setup_commands:
  - python -m pip install -q 'boto3>=1.26'
worker_setup_commands: []

# `ray stop` first: a repeated `ray up` must not find a Ray already running in the container.
# `ulimit -n`: the head's GCS holds a connection per worker process of the whole cluster.
# The head listens on 6379 for workers. Its dashboard (the job server, 8265) listens on loopback
# only: the `ray dashboard` tunnel forwards to localhost on the head, which the container shares
# (the launcher runs it with --net=host), and nothing else needs it. The autoscaler reads the
# bootstrap config that the launcher copied to the head.
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml --dashboard-host=127.0.0.1
# Workers join the head at the address the launcher puts in RAY_HEAD_IP, on the head's --port.
worker_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
