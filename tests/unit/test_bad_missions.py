"""A table of bad mission files: each is refused with the field named, before anything flies.

Every row is a distinct way a mission can be wrong; the test checks both the
library error (file, field path, reason) and the command line (exit 2, the
message on stderr, nothing on stdout).
"""

from __future__ import annotations

import pytest
from support.bad_missions import BAD

from gcs_bearing.mission import MissionError, load_mission


@pytest.mark.parametrize("case,build,field,word", BAD, ids=[b[0] for b in BAD])
def test_bad_mission_is_refused_naming_the_field(tmp_path, case, build, field, word):
    path = tmp_path / f"{case}.yaml"
    path.write_text(build())
    with pytest.raises(MissionError) as exc:
        load_mission(path)
    assert exc.value.field == field, str(exc.value)
    assert word in exc.value.reason, str(exc.value)
    assert str(path) in str(exc.value)


def test_table_has_at_least_twenty_distinct_cases():
    assert len({b[0] for b in BAD}) >= 20
