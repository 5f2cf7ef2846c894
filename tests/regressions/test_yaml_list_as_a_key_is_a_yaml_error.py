"""Regression: a list or mapping used as a YAML key (``? [1, 2]``) raised a bare
``TypeError: unhashable type: 'list'`` from the duplicate-key check of
``config_files._UniqueKeySafeLoader``, a traceback instead of a message. Now it is
SafeLoader's own "found unhashable key" error, with the file and the line."""
import pytest

import stlcbf_gym as sg


@pytest.mark.parametrize("key", ["[1, 2]", "{a: 1}"])
def test_a_list_or_mapping_as_a_key_is_a_yaml_error_with_its_line(tmp_path, key):
    path = tmp_path / "s.yaml"
    path.write_text(f"name: x\n? {key}\n: 3\n")
    with pytest.raises(sg.ScenarioError, match=r"s\.yaml': YAML syntax error at line 2, column 3: found unhashable key"):
        sg.load_scenario(path)  # the key starts at column 3 of line 2
