"""The arm controller process ``uam-arm``: a Zenoh-only node that answers every arm state of the plant
with the joint torques of the joint law (``uam_sitl.control.joint.JointController``).

- ``config``: ``ArmConfig`` (TOML ``[arm]``): joint ranges, controller, input wait bound.
- ``targets``: pure target handling (clamp to the joint range, NaN keeps a joint's target).
- ``node``: ``ArmNode``, the Zenoh wiring and the lockstep ordering (ARCHITECTURE.md).
- ``main``: the command line (``uam-arm --instance I``).
"""
