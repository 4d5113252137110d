# The one image for preprocessing (Ray head and workers) and training (torchrun, SLURM, Kubernetes).
#   docker build -f infra/docker/Dockerfile -t sm4rt-platform:0.1.0 .
FROM nvidia/cuda:12.8.1-cudnn-runtime-ubuntu24.04

ENV DEBIAN_FRONTEND=noninteractive PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    VIRTUAL_ENV=/opt/venv PATH=/opt/venv/bin:$PATH
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3 python3-venv python3-dev build-essential git ca-certificates libgl1 libglib2.0-0 \
        libx11-6 libudev1 \
    && rm -rf /var/lib/apt/lists/* \
    && python3 -m venv $VIRTUAL_ENV

WORKDIR /opt/sm4rt
# Dependencies first (cached layer): the CUDA build of torch, then every other package at the
# version of the repository's one lock (requirements.lock, `make lock`), as make run/test and CI.
COPY requirements.lock requirements.lock
RUN pip install --upgrade pip \
    && pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cu128 \
    && pip install -r requirements.lock
COPY . .
RUN pip install --no-deps -e . && python -c "import pipeline, model, train, open3d"  # open3d: the TSDF of da3bench

# Ray needs a large /dev/shm: run with --shm-size=16g (docker) or an emptyDir medium Memory (k8s).
CMD ["python", "-m", "pipeline.preprocess", "--help"]
