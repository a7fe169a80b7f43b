# uam-sitl: one image for every process of the stack (router, plant, autopilot, arm controller, GCS).
# Build from the repository root:  docker build -f docker/Dockerfile -t uam-sitl .
FROM python:3.12-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MAVLINK20=1

# Non-root user; numba and matplotlib caches in its home (the source tree stays read-only for it).
RUN useradd --create-home --uid 1000 uam
ENV NUMBA_CACHE_DIR=/home/uam/.cache/numba \
    MPLCONFIGDIR=/home/uam/.cache/matplotlib

WORKDIR /app
# The project from its own pyproject, installed as the README installs it.
COPY pyproject.toml README.md ./
COPY uam_sitl ./uam_sitl
COPY autopilot ./autopilot
COPY arm_controller ./arm_controller
COPY ground_station ./ground_station
COPY benchmarks ./benchmarks
RUN python -m pip install --upgrade pip && python -m pip install -e . \
    && python -c "import uam_sitl, autopilot, arm_controller, ground_station"

USER uam
WORKDIR /home/uam
# Run folders, parameter files and ground-station output go here (a volume in compose.yaml).
RUN mkdir -p /home/uam/runs /home/uam/.cache && mkdir -m 0700 /home/uam/zenoh
# Compile the numba kernels into the image (NUMBA_CACHE_DIR): containers start without a compile storm.
RUN uam-sitl warmup
VOLUME ["/home/uam/runs", "/home/uam/zenoh"]

CMD ["uam-sitl", "--help"]
