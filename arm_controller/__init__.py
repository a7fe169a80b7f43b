"""The arm controller process ``uam-arm``: a Zenoh-only node that answers every arm state of the plant
with the joint torques of the joint law (``uam_sitl.control.joint.JointController``).

- ``config``: ``ArmConfig`` (TOML ``[arm]``): joint ranges, controller, input wait bound.
- ``targets``: pure target handling (clamp to the joint range, NaN keeps a joint's target).
- ``inputs``: ``InputPolicy``, the pure t_{k-1} rule: which vehicle state and setpoint answer an arm state.
- ``law``: ``build_joint_law`` (the one constructor) and ``LawInForce`` (the autopilot's law put in
  force at a step boundary, acknowledged).
- ``worker``: ``Answerer``, the threads: inline answers, the worker that waits for late inputs.
- ``node``: ``ArmNode``, the Zenoh endpoint (``uam_sitl.contracts.bus.BusNode``).
- ``main``: the command line (``uam-arm --instance I``).
"""
