"""Options pickles of every protocol load (issue 26): protocols 0 and 1 build an
``argparse.Namespace`` through ``copyreg._reconstructor``, admitted for a Namespace only."""

import argparse
import pickle

import pytest

from neural.io.deepreach.safe_pickle import load_namespace
from reachbench.core.errors import UsageError


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_a_namespace_of_every_protocol_loads(tmp_path, protocol):
    path = tmp_path / "orig_opt.pickle"
    path.write_bytes(pickle.dumps(argparse.Namespace(num_hl=3, model="sine"), protocol=protocol))
    assert load_namespace(path) == {"num_hl": 3, "model": "sine"}


def test_the_reconstructor_builds_nothing_but_a_namespace(tmp_path):
    path = tmp_path / "orig_opt.pickle"
    # copy_reg._reconstructor(object, object, None): an admitted global, another class
    path.write_bytes(b"ccopy_reg\n_reconstructor\n(c__builtin__\nobject\nc__builtin__\nobject\n"
                     b"NtR.")
    with pytest.raises(UsageError, match="for argparse.Namespace only"):
        load_namespace(path)
