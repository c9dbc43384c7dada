import numpy as np

from lerobot_graphdiff.sim import joint_velocity as jv
from lerobot_graphdiff.sim.make import JOINT_VELOCITY, make_task_env


def test_fix_detection_matches_installed_robosuite():
    import robosuite

    # robosuite 1.5.2 assigns the read-only property in __init__; 1.5.1 (pinned) does not.
    needed = jv.joint_velocity_controller_needs_fix()
    assert needed == (robosuite.__version__ == "1.5.2")
    jv.ensure_joint_velocity_controller()
    assert not jv.joint_velocity_controller_needs_fix()


def test_fix_gives_the_property_a_setter_that_keeps_gravity_compensation():
    class Faulty:
        """Mimics robosuite 1.5.2: __init__ assigns to a read-only property."""

        qvel_index = [0, 1]

        class sim:
            class data:
                qfrc_bias = np.array([3.0, 4.0, 5.0])

        @property
        def torque_compensation(self):
            return self.sim.data.qfrc_bias[self.qvel_index]

    try:
        Faulty().torque_compensation = True
        raise AssertionError("the faulty class must refuse the assignment")
    except AttributeError:
        pass
    Faulty.torque_compensation = property(jv._get_torque_compensation, jv._set_torque_compensation)
    obj = Faulty()
    obj.torque_compensation = None  # kwargs.get(...) default
    assert np.allclose(obj.torque_compensation, [3.0, 4.0])
    obj.torque_compensation = False
    assert np.allclose(obj.torque_compensation, 0.0)


def test_joint_velocity_env_tracks_commands_in_the_shared_range():
    env = make_task_env("Lift", JOINT_VELOCITY)
    env.reset()
    ctrl = env.robots[0].part_controllers["right"]
    assert np.allclose(ctrl.output_max, jv.JOINT_VELOCITY_LIMIT)
    q0 = env.sim.data.qpos[:7].copy()
    action = np.zeros(8)
    action[0] = 0.5  # 0.5 * 1.5 rad/s = 0.75 rad/s for 10 steps at 20 Hz -> 0.375 rad
    for _ in range(10):
        env.step(action)
    dq = env.sim.data.qpos[:7] - q0
    assert abs(dq[0] - 0.375) < 0.03
    assert np.abs(dq[1:]).max() < 0.03  # gravity compensation: the other joints hold (nearly) still
    env.close()
