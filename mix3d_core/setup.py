"""mix3d_core: installs with `pip install -e mix3d_core` and with colcon (ament_python)."""
from setuptools import find_packages, setup

package_name = "mix3d_core"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={"mix3d_core": ["configs/*.yaml", "configs/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    description="ROS-free library of mix3d (models, fusion, policy, data, training, eval, CLI).",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={"console_scripts": ["mix3d = mix3d_core.cli.main:main"]},
)
