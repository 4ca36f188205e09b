"""sim_bridge: installs with `pip install -e sim_bridge` and with colcon (ament_python)."""
from glob import glob

from setuptools import find_packages, setup

package_name = "sim_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={"sim_bridge": ["assets/*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    description="MuJoCo WidowX-like robot, Bridge-style tasks and the sim node.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": ["sim_node = sim_bridge.ros.sim_node:main"],
        # how mix3d_core finds this sim without importing it (mix3d_core.envs.registry)
        "mix3d.environments": ["mujoco = sim_bridge.backend:MujocoBackend"],
    },
)
