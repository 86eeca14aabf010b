"""Start-up (issue 21): the replay's, the command line's and the nodes' start-up load no scipy.

Each check runs in a fresh interpreter and reads ``sys.modules``. What is allowed to import
scipy, lazily, where it is used and never on these paths:

- ``satphase.core.estimator``: ``scipy.optimize.brentq``, on the rare error path where the
  loop return's root finding fails (to raise what scipy raises);
- ``satphase.core.rigid_body``: ``scipy.special`` / ``scipy.integrate`` in the closed forms
  of :class:`~satphase.core.rigid_body.RigidBodyOrbit` (validation, the scenarios' exact
  loops); its ``rigid_body_period``, which the loop check uses, is plain floats;
- ``satphase.core.scenarios``: the exact loops of the rigid and gyrostat scenarios
  (``satphase simulate`` computes them only when asked; the truth is satphase.core.dop853);
- the tools (``tools/generate_tableaus.py`` reads scipy's classes) and the tests.

No node needs scipy: the predictor's, the simulator's, the recorder's and the demo's modules
are checked too (when rclpy is installed). ``satphase --version`` loads neither scipy nor
numpy nor yaml. These are module checks, not timings (bench/bench_startup.py measures).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest

#: The modules a start-up path imports (the console scripts' modules among them).
STARTUP_MODULES = ('satphase.cli', 'satphase.replay', 'satphase.core.kernel',
                   'satphase.simulate')
NODE_MODULES = ('satphase.nodes.attitude_predictor', 'satphase.nodes.telemetry_simulator',
                'satphase.nodes.recorder', 'satphase.nodes.demo')

#: Prints, for each module imported in turn, the packages of interest it brought in.
_PROBE = '''
import importlib, json, sys
watched = ("scipy", "numpy", "yaml", "matplotlib", "dask", "distributed", "rclpy")
def loaded():
    return sorted({m.split(".")[0] for m in sys.modules} & set(watched))
out = {}
for name in sys.argv[1:]:
    importlib.import_module(name)
    out[name] = loaded()
print(json.dumps(out))
'''


def _loaded(*modules: str) -> dict[str, list[str]]:
    """The watched packages loaded after importing each of ``modules`` (cumulative)."""
    out = subprocess.run([sys.executable, '-c', _PROBE, *modules], check=True,
                         capture_output=True, text=True).stdout
    result: dict[str, list[str]] = json.loads(out)
    return result


@pytest.mark.parametrize('module', STARTUP_MODULES)
def test_a_start_up_module_loads_no_scipy(module):
    """Each on its own: what it imports (not what a whole run may import later)."""
    loaded = _loaded(module)[module]
    assert 'scipy' not in loaded, loaded
    # Nor what only one subcommand needs: the report's matplotlib, batch's dask, the nodes'
    # rclpy.
    assert not {'matplotlib', 'dask', 'distributed', 'rclpy'} & set(loaded), loaded


def test_the_command_line_module_loads_no_numpy_nor_yaml():
    """``satphase --version`` and the parser: no numpy, no yaml, no scipy at all."""
    assert _loaded('satphase.cli')['satphase.cli'] == []


@pytest.mark.ros
def test_the_node_modules_load_no_scipy():
    if importlib.util.find_spec('rclpy') is None:
        pytest.skip('rclpy is not installed')
    for module, loaded in _loaded(*NODE_MODULES).items():
        assert 'scipy' not in loaded, (module, loaded)
        assert not {'matplotlib', 'dask', 'distributed'} & set(loaded), (module, loaded)


_RUN = '''
import json, sys
from satphase.cli import main
watched = ("scipy", "numpy", "yaml", "matplotlib", "dask", "distributed", "rclpy")
def loaded():
    return sorted({m.split(".")[0] for m in sys.modules} & set(watched))
out = {}
try:
    main(["--version"])
except SystemExit:
    pass
out["--version"] = loaded()
bag, replayed = sys.argv[1:]
main(["simulate", "rigid", "-o", bag, "--duration", "0.01", "--rate", "20", "-q"])
out["simulate"] = loaded()
main(["replay", bag, "-o", replayed, "-q"])
out["replay"] = loaded()
print(json.dumps(out))
'''


def test_version_simulate_and_replay_run_without_scipy(tmp_path):
    """Whole commands, in one process in turn: ``satphase --version``, ``simulate`` of a
    one-sample bag and its ``replay`` (the kernel chosen, the bag read, the estimator run,
    the output written) load no scipy; ``--version`` no numpy nor yaml either."""
    out = subprocess.run([sys.executable, '-c', _RUN, str(tmp_path / 'one.mcap'),
                          str(tmp_path / 'out.mcap')], check=True, capture_output=True,
                         text=True, cwd=tmp_path).stdout
    loaded = json.loads(out.splitlines()[-1])
    assert loaded['--version'] == [], loaded
    assert loaded['replay'] == ['numpy', 'yaml'], loaded
    assert (tmp_path / 'out.mcap').stat().st_size > 0
