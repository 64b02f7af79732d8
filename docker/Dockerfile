# The project's image. Every node of cluster.yaml runs it; on its own it runs the main job (the
# smoke study, its analysis and report):
#
#   docker build -f docker/Dockerfile -t ghcr.io/shaprl/shaprl-ray:latest .
#   mkdir -p runs && docker run --rm -v "$PWD/runs:/home/shaprl/runs" ghcr.io/shaprl/shaprl-ray:latest
#
# (runs/ made first, or Docker creates it owned by root and the image's user cannot write there.)
#
# The build context is the repository root (see .dockerignore). Build arguments, whose defaults
# are what a machine that reaches Docker Hub and PyTorch's index wants:
#   BASE_IMAGE   a Debian image with Python 3.11 (python3 and its venv module)
#   TORCH        torch's build: cpu, or a CUDA build such as cu126 (its CUDA libraries unlocked)
#   TORCH_INDEX  PyTorch's index of that build; empty: pip's own indexes and docker/wheels/ only
#   JAX_CUDA     empty (the lock's CPU jaxlib only), or JAX's CUDA plugin for the SBX learners of
#                `backend = "sbx"` on GPU trials: cuda12 or cuda13 (jax[cuda12] at the lock's jax
#                release; its CUDA libraries unlocked, like torch's). The CUDA image variant:
#                --build-arg TORCH=cu126 --build-arg JAX_CUDA=cuda12
# docker/image.py builds it with neither (a Debian base made by debootstrap, the CPU wheel
# through docker/wheels/), with podman where no Docker engine runs; as root there:
#
#   python docker/image.py build        # localhost/shaprl-ray:local
#   install -d -o 1000 -g 1000 runs     # the image's user writes it (rootful podman maps no uids)
#   podman --runtime runc --cgroup-manager cgroupfs run --rm --ulimit nofile=20000:20000 \
#       --ulimit nproc=32768:32768 -v "$PWD/runs:/home/shaprl/runs" localhost/shaprl-ray:local
#
# (as another user, rootless: --userns=keep-id:uid=1000,gid=1000, and runs/ stays the user's).
ARG BASE_IMAGE=python:3.11-slim

# What both stages share: the user and the environment.
FROM ${BASE_IMAGE} AS base
# A non-root user. uid 1000 is the AMI's ssh user on the cluster's hosts, so the working dir that
# cluster.yaml bind-mounts over ~/shaprl-ray keeps readable, writable ownership in the container.
RUN useradd --create-home --uid 1000 --shell /bin/bash shaprl
# HOME in the image's own environment: Ray's launcher reads it to expand `~` in file_mounts.
ENV HOME=/home/shaprl \
    VIRTUAL_ENV=/home/shaprl/venv \
    PATH=/home/shaprl/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# The dependencies, every one at its locked version (requirements/lock.txt: the runtime set, no
# dev extras), into a venv that the runtime stage copies whole. Nothing of this stage's own
# (the wheels, pip's downloads) reaches the image.
FROM base AS build
ARG TORCH=cpu
ARG TORCH_INDEX=https://download.pytorch.org/whl/${TORCH}
ARG JAX_CUDA=
USER shaprl
WORKDIR /home/shaprl/shaprl-ray
COPY requirements/lock.txt requirements/lock.txt
COPY docker/wheels/ /tmp/wheels/
# torch first, its build chosen here (the lock pins only the release): PyPI's torch of the same
# release for Linux is the CUDA build. Then the lock, which finds torch satisfied; pip check
# proves the set consistent.
RUN python3 -m venv "$VIRTUAL_ENV" \
    && python -m pip install --no-cache-dir -q -c requirements/lock.txt pip \
    && python -m pip install --no-cache-dir -q -c requirements/lock.txt --find-links /tmp/wheels \
       ${TORCH_INDEX:+--extra-index-url "$TORCH_INDEX"} "torch==$(sed -n 's/^torch==//p' requirements/lock.txt)+${TORCH}" \
    && python -m pip install --no-cache-dir -q -r requirements/lock.txt \
    && if [ -n "$JAX_CUDA" ]; then python -m pip install --no-cache-dir -q -c requirements/lock.txt \
         "jax[$JAX_CUDA]==$(sed -n 's/^jax==//p' requirements/lock.txt)"; fi \
    && python -m pip check

FROM base AS runtime
# No OpenGL or GLib: trials train and evaluate headless (MuJoCo without a GL context, PyBullet in
# DIRECT mode, matplotlib's Agg backend), and none of their libraries links GL at load time.
# Rendering would need libgl1 (or libegl1 with MUJOCO_GL=egl).
# rsync and openssh-client are for Ray's cluster launcher: it copies its bootstrap files into the
# container with rsync, and the autoscaler in the head's container reaches the workers over ssh.
# Their versions are the base's Debian release's (the Python side, which decides the results,
# is the lock's).
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends rsync openssh-client \
    && apt-get clean && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin
USER shaprl
WORKDIR /home/shaprl/shaprl-ray
# The venv, writable by the user (cluster.yaml's head installs boto3 into it).
COPY --from=build --chown=shaprl:shaprl /home/shaprl/venv /home/shaprl/venv
# The project, editable at ~/shaprl-ray (cluster.yaml mounts the user's checkout over it), with
# no dependencies of its own to fetch: the venv holds them all. README.md is the package's
# readme; jobs/ holds the Ray job scripts the cluster runs.
COPY --chown=shaprl:shaprl pyproject.toml README.md ./
COPY --chown=shaprl:shaprl requirements ./requirements
COPY --chown=shaprl:shaprl shaprl_ray ./shaprl_ray
COPY --chown=shaprl:shaprl jobs ./jobs
RUN python -m pip install --no-cache-dir -q --no-deps -e . \
    && python -m pip check \
    && shaprl --help >/dev/null && ray --version

ENTRYPOINT ["shaprl"]
CMD ["demo", "--study", "smoke", "--out", "/home/shaprl/runs/demo"]
