# mix3d on a real ROS 2 Jazzy base image: ROS from apt, Python deps from PyPI, colcon build.
# Build from the repository root:  docker build -f docker/Dockerfile -t mix3d:jazzy .
FROM ros:jazzy

ENV DEBIAN_FRONTEND=noninteractive \
    PIP_BREAK_SYSTEM_PACKAGES=1 \
    PIP_NO_CACHE_DIR=1 \
    MUJOCO_GL=egl \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip python3-colcon-common-extensions \
        ros-jazzy-rmw-fastrtps-cpp ros-jazzy-diagnostic-msgs ros-jazzy-trajectory-msgs \
        libegl1 libgl1 libgles2 libosmesa6 ffmpeg \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/mix3d
# Python dependencies first (layer cache): everything in requirements.txt except the PyPI ROS
# wheels and colcon, which apt provides on this image. CPU torch wheels by default.
COPY requirements.txt /tmp/requirements.txt
RUN grep -vE '^(ros-jazzy-|colcon-)' /tmp/requirements.txt > /tmp/requirements-docker.txt \
    && pip3 install --extra-index-url https://download.pytorch.org/whl/cpu -r /tmp/requirements-docker.txt

COPY mix3d_core ./mix3d_core
COPY mix3d_ros ./mix3d_ros
COPY sim_bridge ./sim_bridge
COPY ros2_ws/src/mix3d_msgs ./ros2_ws/src/mix3d_msgs
RUN cd ros2_ws/src && ln -s ../../mix3d_core mix3d_core && ln -s ../../mix3d_ros mix3d_ros \
        && ln -s ../../sim_bridge sim_bridge \
    && . /opt/ros/jazzy/setup.sh \
    && cd /opt/mix3d/ros2_ws && colcon build --cmake-args -DBUILD_TESTING=OFF

COPY docker/entrypoint.sh /entrypoint.sh
RUN chmod +x /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "mix3d_ros", "policy_node"]
