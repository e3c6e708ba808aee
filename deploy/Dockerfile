# syntax=docker/dockerfile:1
# One image for the Ray head, the Ray workers and the API. Build it from the repository root:
#   docker build -f deploy/Dockerfile -t hcsp:cpu .
#   docker build -f deploy/Dockerfile --build-arg TORCH=cuda -t hcsp:cuda .
# The Python environment comes from requirements/install.sh, the steps `make install` runs (less
# the dev extra), so the image and a development checkout cannot drift apart.
FROM python:3.11-slim-bookworm

# cpu: torch from PyTorch's CPU wheel index (a small image for rollout workers and the head);
# cuda: torch from PyPI, a CUDA build that brings its own CUDA libraries (the node's NVIDIA driver
# is all a learner's GPU node needs).
ARG TORCH=cpu

# wget: KubeRay's readiness and liveness probes run it in the Ray containers. MuJoCo's physics
# needs no GL (MUJOCO_GL=disable below), so neither EGL nor OSMesa is installed.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends wget \
    && rm -rf /var/lib/apt/lists/*

ENV VIRTUAL_ENV=/opt/hcsp \
    PATH=/opt/hcsp/bin:$PATH \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=disable \
    RAY_USAGE_STATS_ENABLED=0
RUN python -m venv /opt/hcsp

WORKDIR /app
# torch in its own layer: the largest download, and it changes only with requirements/.
COPY requirements requirements
RUN case "$TORCH" in \
        cpu) TORCH_INDEX=https://download.pytorch.org/whl/cpu ;; \
        cuda) TORCH_INDEX= ;; \
        *) echo "build argument TORCH must be cpu or cuda, got '$TORCH'" >&2; exit 1 ;; \
    esac \
    && TORCH_INDEX="$TORCH_INDEX" requirements/install.sh torch /opt/hcsp/bin/pip

COPY pyproject.toml README.md ./
COPY sim sim
COPY workers workers
COPY league league
COPY api api
RUN requirements/install.sh hcsp /opt/hcsp/bin/pip
COPY presets presets
COPY checkpoints checkpoints

# A fixed numeric UID, so that a pod's `runAsNonRoot: true` can be checked against it. The code
# stays root-owned and read-only; runs/ (the default database and artifacts) is the user's.
RUN useradd --create-home --uid 1000 --user-group --shell /bin/bash hcsp \
    && mkdir /app/runs \
    && chown hcsp:hcsp /app/runs
USER 1000:1000

# KubeRay and the Ray cluster launcher start Ray with a command of their own (bash), which
# replaces this entry point; `docker run IMAGE league run presets/smoke.toml` runs hcsp.
ENTRYPOINT ["hcsp"]
CMD ["--help"]
