# sonar-proposald: the proposal service (numpy + onnxruntime + eclipse-zenoh; no torch, no OpenCV).
#
#   docker build -t sonar-proposals .
#   docker run --rm -p 7447:7447 sonar-proposals                      # listen on tcp/0.0.0.0:7447
#   docker run --rm sonar-proposals -m client -e tcp/ROUTER:7447      # or join a Zenoh router
#   docker run --rm --network host sonar-proposals -m peer -e tcp/localhost:7447 --ros2
#                                                  # a ROS 2 node next to rmw_zenohd (README "Use from ROS 2")
#
# Stage 1 builds the project's wheel; stage 2 installs that wheel (base dependencies only, from
# binary wheels, plus the ros2 extra: rosbags and xxhash for --ros2) on a slim Python and runs the
# service as an unprivileged user.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM ${PYTHON_IMAGE} AS builder
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
WORKDIR /src
COPY . .
# The build backend (setuptools, wheel) comes from pyproject's [build-system] in an isolated env.
RUN pip wheel --no-deps --wheel-dir /dist . \
    && WHEEL="$(ls /dist/sonar_proposals-*.whl)" \
    && echo "sonar-proposals[ros2] @ file:///tmp/dist/${WHEEL#/dist/}" > /dist/requirements.txt

FROM ${PYTHON_IMAGE}
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
RUN useradd --system --uid 10001 --user-group --create-home --shell /usr/sbin/nologin sonar
COPY --from=builder /dist/ /tmp/dist/
# The base package (numpy, onnxruntime, eclipse-zenoh) and the ros2 extra (rosbags, xxhash: --ros2);
# binary wheels only, no compiler.
RUN pip install --no-cache-dir --only-binary=:all: --requirement /tmp/dist/requirements.txt \
    && rm -rf /tmp/dist
USER 10001:10001
WORKDIR /home/sonar
EXPOSE 7447/tcp
STOPSIGNAL SIGTERM
ENTRYPOINT ["sonar-proposald"]
CMD ["--listen", "tcp/0.0.0.0:7447", "--log-format", "json"]
