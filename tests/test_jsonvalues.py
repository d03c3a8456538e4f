"""The one JSON encoding (pipeline/study/jsonvalues.py), shared by config, the case id and
messages."""

import json
import subprocess
import sys

import numpy as np

from pipeline.study.jsonvalues import dumps, plain
from pipeline.study.schema import Scenario


def test_plain_makes_numpy_and_nonfinite_values_json_safe():
    doc = plain(
        {
            "a": np.array([1, 2]),
            "b": (np.float64(0.5), np.int64(3), np.bool_(True)),
            "c": float("inf"),
            "d": np.array([np.nan, -np.inf]),
            4: "x",
        }
    )
    assert doc == {
        "a": [1.0, 2.0],
        "b": [0.5, 3, True],
        "c": "Infinity",
        "d": ["NaN", "-Infinity"],
        "4": "x",
    }
    assert type(doc["b"][1]) is int and type(doc["b"][2]) is bool
    json.loads(dumps(doc))  # no NaN literals: strict JSON parses it


def test_config_values_encode_the_same_with_or_without_numpy_scalars():
    sc = Scenario()
    as_numpy = {k: (np.float64(v) if isinstance(v, float) else v) for k, v in sc.to_dict().items()}
    assert dumps(plain(as_numpy)) == dumps(sc.to_dict())


def test_config_stays_numpy_free():
    # `--help` and `list` import config; numpy would triple their start-up time.
    code = "import sys, pipeline.study.load; sys.exit('numpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
