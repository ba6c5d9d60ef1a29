"""Learning environments on the synthetic twin (gymnasium); importing this registers them.

``gymnasium.make("kerchief/Spin-v0")`` after ``import kerchief.envs`` (or
``gymnasium.make("kerchief.envs:kerchief/Spin-v0")``); see :mod:`kerchief.envs.spin`.
"""

from __future__ import annotations

import gymnasium

from kerchief.envs.spin import ENV_ID

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="kerchief.envs.spin:SpinEnv")
