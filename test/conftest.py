"""Shared pytest fixtures.

``ros_domain`` gives the whole test session its own ROS_DOMAIN_ID (derived from the pid), set
in the environment before any rclpy.init, so parallel test runs on one machine do not see
each other's nodes, and points ROS_LOG_DIR at a temporary directory (unless already set).
Child processes started by tests inherit both.

``ros_context`` is a fresh, initialised rclpy Context per test, shut down afterwards; create
nodes and executors with ``context=ros_context`` so no test touches rclpy's global context.
"""

import os

import pytest

# Fast DDS uses ports 7400 + 250 * domain (+ offsets), which limits usable ids to 0..232: above
# that, creating a participant ends the whole process with exit code 1 and no Python error
# ("Calculated port number is too high"), so a test process would vanish without a report.
# The process tests add DOMAIN_OFFSETs of up to 62 (test_curved_road.py: 61 + 1) to this
# session's id: 1..160 keeps every sum within 232 and clear of the default domain 0.
_DOMAIN_SPAN = 160


@pytest.fixture(scope="session")
def ros_domain(tmp_path_factory):
    saved = {name: os.environ.get(name) for name in ("ROS_DOMAIN_ID", "ROS_LOG_DIR")}
    domain_id = 1 + os.getpid() % _DOMAIN_SPAN
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    # rcl writes log files under ~/.ros/log by default (and fails without HOME): keep test
    # runs' logs in pytest's temporary directory unless the caller chose a place.
    os.environ.setdefault("ROS_LOG_DIR", str(tmp_path_factory.mktemp("ros_log")))
    yield domain_id
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


@pytest.fixture
def ros_context(ros_domain):
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    yield context
    context.try_shutdown()
