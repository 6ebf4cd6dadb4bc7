"""Output paths are checked before any work: a file where a folder should be, or a folder under a
file, is named at once (and nothing is created by the check)."""

from __future__ import annotations

from pathlib import Path

import pytest

from wvn.errors import InputError
from wvn.paths import check_output_file, check_output_folder, prepare_output


def test_output_folder(tmp_path: Path) -> None:
    new = tmp_path / "a" / "b"
    assert check_output_folder(new) == new and not (tmp_path / "a").exists()
    assert prepare_output(new).is_dir()
    assert check_output_folder(new) == new  # an existing folder is fine
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match=r"--out .*file exists and is not a folder"):
        check_output_folder(tmp_path / "file", "--out")
    with pytest.raises(
        InputError, match=r"cannot create --out .*file/x/y: .*file exists and is no"
    ):
        check_output_folder(tmp_path / "file" / "x" / "y", "--out")
    with pytest.raises(InputError, match=r"the output folder .* exists and is not a folder"):
        prepare_output(tmp_path / "file")
    assert check_output_folder("relative-never-made") == Path("relative-never-made")


def test_output_file(tmp_path: Path) -> None:
    target = tmp_path / "new" / "r.json"
    assert check_output_file(target, "--json") == target and not target.parent.exists()
    with pytest.raises(InputError, match=r"--json .* is a folder, not a file"):
        check_output_file(tmp_path, "--json")
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match=r"cannot create --json .*: .*file exists and is not a"):
        check_output_file(tmp_path / "file" / "r.json", "--json")
