"""gaitware's own data files (pipeline/io/resources.py): a TOML parsed once while unchanged."""
from pipeline.io import resources


def test_a_toml_is_read_again_when_it_changes_and_each_caller_gets_its_own(tmp_path):
    path = tmp_path / "set.toml"
    path.write_text('name = "a"\nroles = { LASI = "asis" }\n')
    first = resources.read_toml(path)
    first["roles"]["LASI"] = "changed by a caller"
    assert resources.read_toml(path) == {"name": "a", "roles": {"LASI": "asis"}}
    path.write_text('name = "b"\nroles = { LASI = "asis" }\n')       # the same size, rewritten
    assert resources.read_toml(path)["name"] == "b"
