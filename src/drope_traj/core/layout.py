"""The two time layouts every stage shares: WOMD's 10 Hz scenario and the policy's 2 Hz tokens.

One home for them so that "91", "current index 10" and "19 tokens" are never spelled again: the
WOMD names (``WOMD_*``) count 10 Hz steps of a ``ScenarioArrays`` / WOSAC rollout, the token names
(``TOKEN_*``) count 2 Hz steps of a ``SceneBatch``. Below every stage: any package may import this
module, and it imports nothing of the project.

::

    WOMD index   0 ... 10 | 11 ............ 90     (10 Hz, WOMD_DT = 0.1 s)
    token step   0  1  2  | 3 ............. 18     (2 Hz, every TOKEN_STRIDE-th WOMD index)
                 history  | future (simulated, scored)
"""

from __future__ import annotations

#: WOMD scenario: 91 logged steps at 10 Hz (9.1 s), the current step at index 10.
WOMD_NUM_STEPS = 91
WOMD_CURRENT_INDEX = 10
WOMD_DT = 0.1  # s
#: The simulated future WOSAC scores: WOMD indices 11..90.
WOMD_NUM_FUTURE = WOMD_NUM_STEPS - WOMD_CURRENT_INDEX - 1  # 80

#: 2 Hz tokens: WOMD indices 0, 5, ..., 90; the current token is WOMD index 10.
TOKEN_STRIDE = 5  # WOMD steps per token step
TOKEN_DT = 0.5  # s, = TOKEN_STRIDE * WOMD_DT
TOKEN_NUM_STEPS = (WOMD_NUM_STEPS - 1) // TOKEN_STRIDE + 1  # 19
TOKEN_CURRENT_STEP = WOMD_CURRENT_INDEX // TOKEN_STRIDE  # 2
TOKEN_NUM_FUTURE = TOKEN_NUM_STEPS - TOKEN_CURRENT_STEP - 1  # 16

__all__ = [
    "TOKEN_CURRENT_STEP",
    "TOKEN_DT",
    "TOKEN_NUM_FUTURE",
    "TOKEN_NUM_STEPS",
    "TOKEN_STRIDE",
    "WOMD_CURRENT_INDEX",
    "WOMD_DT",
    "WOMD_NUM_FUTURE",
    "WOMD_NUM_STEPS",
]
