"""A Ctrl-C that lands in a compiled (numba) call reached the caller as
``SystemError("CPUDispatcher(...) returned a result with an exception set")``: evaluate
counted it as a failed episode and went on (exit 1, not 130), a single filter took it for
a solver fault and braked, and SB3 training missed its interrupt handler. The public
entry points now raise the ``KeyboardInterrupt`` itself (stlcbf_gym.interrupts)."""
import subprocess
import sys

import pytest

from stlcbf_gym.interrupts import raise_if_interrupted

LOOP = """
import os, signal, threading, numpy as np
import stlcbf_gym as sg
from stlcbf_gym.envs.vector import StationVectorEnv
kind = {kind!r}
if kind == "vector":
    env = StationVectorEnv(1024, sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml"), shield="adaptive")
    env.reset(seed=0)
    act = np.zeros((1024, 3))
else:
    env = sg.StationEnv(sg.CONFIG_DIR / "example1.yaml")
    env.reset(seed=0)
    act = np.zeros(3, dtype=np.float32)
threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
try:
    while True:
        out = env.step(act)
        if kind == "single" and (out[2] or out[3]):
            env.reset(seed=0)
except BaseException as err:
    print(type(err).__name__)
"""


@pytest.mark.parametrize("kind", ["single", "vector"])
def test_ctrl_c_while_stepping_raises_keyboard_interrupt(kind):
    for _ in range(3):  # the signal lands somewhere else each time
        done = subprocess.run([sys.executable, "-c", LOOP.format(kind=kind)], capture_output=True, text=True,
                              timeout=300)
        assert done.stdout.strip() == "KeyboardInterrupt", done.stdout + done.stderr[-2000:]


def test_raise_if_interrupted_follows_the_chain():
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as inner:
            raise SystemError("returned a result with an exception set") from inner
    except SystemError as err:
        with pytest.raises(KeyboardInterrupt):
            raise_if_interrupted(err)
    raise_if_interrupted(ValueError("a plain error"))  # no interrupt behind it: returns
