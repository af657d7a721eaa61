"""ament_python package setup for iann_mppi_ros.

Works both under colcon (ROS 2 install: setup.cfg puts the console scripts into
lib/iann_mppi_ros so `ros2 run iann_mppi_ros <name>` finds them) and under pip in the
project's virtual environment (scripts/setup.sh: console scripts land in .venv/bin).
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = "iann_mppi_ros"

# Every executable of the package, one "name = module:function" entry each. Add nodes and
# tools here (e.g. "planner_node = iann_mppi_ros.nodes.planner_node:main").
CONSOLE_SCRIPTS = [
    "iann-mppi = iann_mppi_ros.tools.cli:main",
    "sim_node = sim_node.node:main",
    "planner_node = iann_mppi_ros.nodes.planner_node:main",
    "predictor_node = iann_mppi_ros.nodes.predictor_node:main",
    "predictor_probe = iann_mppi_ros.nodes.predictor_probe:main",
    "lifecycle_manager = iann_mppi_ros.nodes.lifecycle_manager:main",
    "autoware_adapter = iann_mppi_ros.nodes.autoware_adapter:main",
    "bag_recorder = iann_mppi_ros.nodes.bag_recorder:main",
    "bag_replay = iann_mppi_ros.nodes.bag_replay:main",
]

setup(
    name=PACKAGE_NAME,
    version="0.1.0",
    packages=find_packages(
        include=[PACKAGE_NAME, f"{PACKAGE_NAME}.*", "sim_node", "sim_node.*"],
        exclude=["test", "test.*"],
    ),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE_NAME}"]),
        (f"share/{PACKAGE_NAME}", ["package.xml"]),
        (f"share/{PACKAGE_NAME}/params", sorted(glob("params/*.yaml") + glob("params/*.xml"))),
        (f"share/{PACKAGE_NAME}/launch", sorted(glob("launch/*.py"))),
        (f"share/{PACKAGE_NAME}/rviz", sorted(glob("rviz/*.rviz"))),
    ],
    # Shipped predictor weights (state dicts + sha256 manifest), loaded at run time.
    package_data={f"{PACKAGE_NAME}.predictors": ["weights/*.pt", "weights/*.json"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="iann_mppi_ros maintainers",
    maintainer_email="iann-mppi@example.com",
    description="IANN-MPPI interaction-aware MPPI merge planner as ROS 2 nodes",
    license="MIT",
    python_requires=">=3.10",
    # "test" is what `colcon test` looks for to run the suite with pytest.
    extras_require={"test": ["pytest", "hypothesis"], "ray": ["ray==2.60.0"]},
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
