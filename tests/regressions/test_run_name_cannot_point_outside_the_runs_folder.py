"""Regression: a training run named ``.`` or ``..`` (``--name ..`` or ``name: ..`` in the
config) passed the name pattern ``[A-Za-z0-9_.-]+``, so ``runs/..`` was the run folder
and ``--overwrite`` would ``shutil.rmtree`` it: the folder that holds ``runs/``. Now the
name is refused, and ``--overwrite`` deletes only a folder that holds a run's files."""
import pytest

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.rl import ConfigError, load_train_config

from helpers import write_train_config  # noqa: E402  (tests/ is on sys.path: its conftest)


@pytest.mark.parametrize("name", [".", ".."])
def test_config_name_dot_or_dotdot_is_refused(tmp_path, name):
    with pytest.raises(ConfigError, match=rf"field 'name' = '{name}'.*not '\.' or '\.\.'"):
        load_train_config(write_train_config(tmp_path, name=name))
    with pytest.raises(ConfigError, match="must name a folder inside the runs folder"):
        load_train_config(CONFIG_DIR / "ppo.yaml", name=name)
