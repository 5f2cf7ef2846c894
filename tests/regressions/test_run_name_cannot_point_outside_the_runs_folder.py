"""Regression: a training run named ``.`` or ``..`` (``--name ..`` or ``name: ..`` in the
config) passed the name pattern ``[A-Za-z0-9_.-]+``, so ``runs/..`` was the run folder
and ``--overwrite`` would ``shutil.rmtree`` it: the folder that holds ``runs/``. Now the
name is refused, and ``--overwrite`` deletes only a folder that holds a run's files."""
import copy

import pytest
import yaml

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.rl import ConfigError, load_train_config


@pytest.mark.parametrize("name", [".", ".."])
def test_config_name_dot_or_dotdot_is_refused(tmp_path, name):
    data = copy.deepcopy(yaml.safe_load((CONFIG_DIR / "ppo.yaml").read_text()))
    data.update(name=name, scenario=str(CONFIG_DIR / "train_station_random.yaml"))
    path = tmp_path / "ppo.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=rf"field 'name' = '{name}'.*not '\.' or '\.\.'"):
        load_train_config(path)
    with pytest.raises(ConfigError, match="must name a folder inside the runs folder"):
        load_train_config(CONFIG_DIR / "ppo.yaml", name=name)
