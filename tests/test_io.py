"""Dataset (HDF5, N-CMAPSS layout) and checkpoint (orbax) round trips."""

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import io


def _rows(rng, n=120):
    W = rng.normal(size=(n, len(io.W_VARS)))
    X_s = rng.normal(size=(n, 3))
    X_v = rng.normal(size=(n, 2))
    T = rng.uniform(size=(n, len(io.T_VARS)))
    Y = rng.uniform(0, 5000, size=(n,))
    unit = np.repeat(np.arange(1, 7), n // 6).astype(np.float64)
    A = np.stack([unit, 1 + (np.arange(n) % 2), np.arange(n) // 4, np.ones(n), np.ones(n), np.arange(n) % 8,
                  np.linspace(0, 10, n)], axis=1)
    return W, X_s, X_v, T, Y, A


def test_dataset_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    W, X_s, X_v, T, Y, A = _rows(rng)
    flights = {"unit": np.arange(12) // 2, "flight": np.arange(12) % 2, "air_time_h": rng.uniform(3, 7, 12)}
    ds = io.make_dataset(W, X_s, X_v, T, Y, A, test_units=[2, 5], X_s_var=("lvdt_1_m", "i_sv_1_a", "mech_gain"),
                         X_v_var=("p1_1_pa", "f_rod_1_n"), flights=flights,
                         raw={"windows": rng.normal(size=(3, 50, 2))}, attrs={"seed": 7, "config": "[scenario]"})
    assert set(np.unique(ds.column("test", "A", "unit"))) == {2.0, 5.0}
    assert 2.0 not in ds.column("dev", "A", "unit")
    assert ds.dev.n_rows + ds.test.n_rows == W.shape[0]
    assert ds.dev.Y.shape == (ds.dev.n_rows, 1)
    path = tmp_path / "fleet.h5"
    io.write_dataset(path, ds)
    back = io.read_dataset(path)
    assert io.datasets_equal(ds, back)
    np.testing.assert_array_equal(back.test.X_s, ds.test.X_s)
    assert back.attrs == {"seed": 7, "config": "[scenario]"}
    # the N-CMAPSS loader idiom reads it unchanged
    with h5py.File(path, "r") as hdf:
        W_dev = np.array(hdf.get("W_dev"))
        A_var = np.array(hdf.get("A_var"))
        A_var = list(np.array(A_var, dtype="U20"))
    np.testing.assert_array_equal(W_dev, ds.dev.W)
    assert A_var == list(io.A_VARS)


def test_dataset_rejects_bad_shapes_and_names(tmp_path):
    rng = np.random.default_rng(1)
    W, X_s, X_v, T, Y, A = _rows(rng)
    with pytest.raises(ValueError, match="X_s_dev has shape"):
        io.make_dataset(W, X_s, X_v, T, Y, A, test_units=[1], X_s_var=("a", "b"), X_v_var=("c", "d"))
    with pytest.raises(ValueError, match="1 to 20 ASCII characters"):
        io.make_dataset(W, X_s, X_v, T, Y, A, test_units=[1], X_s_var=("a", "b", "x" * 21), X_v_var=("c", "d"))
    with pytest.raises(ValueError, match="different row counts"):
        io.make_dataset(W, X_s[:-1], X_v, T, Y, A, test_units=[1], X_s_var=("a", "b", "c"), X_v_var=("c", "d"))


def test_checkpoint_round_trip(tmp_path, getkey):
    path = tmp_path / "ckpt"
    assert io.latest_step(path) is None
    with pytest.raises(FileNotFoundError):
        io.restore_checkpoint(path, {"a": jnp.zeros(2)})
    state = {
        "key": jax.random.split(getkey(), 10),  # typed keys, one per aircraft
        "flight_index": jnp.asarray(17, jnp.int32),
        "fault": {"crack_m": jnp.linspace(0.0, 1e-4, 10), "backlash_m": jnp.full((10,), 2e-5)},
    }
    io.save_checkpoint(path, 17, state)
    later = jax.tree.map(lambda x: x, state) | {"flight_index": jnp.asarray(18, jnp.int32)}
    io.save_checkpoint(path, 18, later)
    assert io.latest_step(path) == 18
    like = jax.tree.map(lambda x: x, state)
    back = io.restore_checkpoint(path, like, step=17)
    assert jax.dtypes.issubdtype(back["key"].dtype, jax.dtypes.prng_key)
    np.testing.assert_array_equal(jax.random.key_data(back["key"]), jax.random.key_data(state["key"]))
    assert int(back["flight_index"]) == 17
    np.testing.assert_array_equal(back["fault"]["crack_m"], state["fault"]["crack_m"])
    # the restored keys draw the same numbers as the saved ones
    np.testing.assert_array_equal(jax.random.uniform(back["key"][3], (4,)), jax.random.uniform(state["key"][3], (4,)))
    assert int(io.restore_checkpoint(path, like)["flight_index"]) == 18
    # re-saving a step (a resumed campaign) replaces it
    io.save_checkpoint(path, 18, later | {"flight_index": jnp.asarray(99, jnp.int32)})
    assert int(io.restore_checkpoint(path, like, step=18)["flight_index"]) == 99


def test_flight_table_flattens_aircraft_major():
    air = np.arange(6.0).reshape(2, 3)
    t = io.flight_table({"air_time_h": air, "severity": np.zeros((2, 3), np.int32)}, test_units=[2])
    np.testing.assert_array_equal(t["unit"], [1, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(t["flight"], [0, 1, 2, 0, 1, 2])
    np.testing.assert_array_equal(t["split"], [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(t["air_time_h"], air.reshape(-1))
    with pytest.raises(ValueError, match="same 2-D shape"):
        io.flight_table({"a": np.zeros((2, 3)), "b": np.zeros((3, 2))})
    with pytest.raises(ValueError, match="reserved"):
        io.flight_table({"unit": np.zeros((2, 3))})


# ----------------------------------------------------------------------------------------------
# Atomic writes: a reader finds the previous file or the new one, whole


def _small_dataset(seed: int) -> io.Dataset:
    rng = np.random.default_rng(seed)
    W, X_s, X_v, T, Y, A = _rows(rng)
    return io.make_dataset(W, X_s, X_v, T, Y, A, test_units=[2], X_s_var=("a_m", "b_pa", "c_n"),
                           X_v_var=("d_m", "e_m"), attrs={"seed": seed})


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if io.TEMPORARY_TAG in p.name)


@pytest.mark.parametrize("exc", [RuntimeError("disk on fire"), KeyboardInterrupt()], ids=["error", "interrupt"])
def test_a_write_that_raises_midway_leaves_the_previous_file_and_no_temporary(tmp_path, exc):
    path = tmp_path / "results.json"
    io.atomic_write_text(path, '{"old": 1}')

    def half(tmp):
        with open(tmp, "w") as f:
            f.write('{"new": ')
            f.flush()
            raise exc

    with pytest.raises(type(exc)):
        io.atomic_write(path, half)
    assert path.read_text() == '{"old": 1}' and _leftovers(tmp_path) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]
    io.atomic_write_text(path, '{"new": 2}')
    assert path.read_text() == '{"new": 2}' and _leftovers(tmp_path) == []


def test_a_dataset_write_that_fails_midway_keeps_the_old_dataset(tmp_path, monkeypatch):
    path = tmp_path / "dataset.h5"
    old = _small_dataset(0)
    io.write_dataset(path, old)
    calls = []
    real = h5py.Group.create_dataset

    def failing(self, *a, **kw):  # the 5th block of the new file fails (a full disk, say)
        calls.append(a[0] if a else kw.get("name"))
        if len(calls) == 5:
            raise OSError(28, "No space left on device")
        return real(self, *a, **kw)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(OSError, match="No space left"):
        io.write_dataset(path, _small_dataset(1))
    monkeypatch.undo()
    assert len(calls) == 5 and _leftovers(tmp_path) == []
    assert io.datasets_equal(io.read_dataset(path), old)


KILLED_WRITER = """
import os, signal, sys
import h5py
from ehsa_jax import io
import numpy as np
sys.path.insert(0, sys.argv[3])
from test_io import _small_dataset

new = _small_dataset(1)
real = h5py.Group.create_dataset
n = [0]

def create(self, *a, **kw):
    n[0] += 1
    if n[0] == int(sys.argv[2]):  # killed outright in the middle of the file, its first blocks written
        self.file.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    return real(self, *a, **kw)

h5py.Group.create_dataset = create
io.write_dataset(sys.argv[1], new)
"""


@pytest.mark.parametrize("at", [2, 15], ids=["first blocks", "names"])
def test_a_dataset_write_killed_midway_leaves_the_old_file_readable(tmp_path, at):
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    path = tmp_path / "dataset.h5"
    old = _small_dataset(0)
    io.write_dataset(path, old)
    before = path.read_bytes()
    proc = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(path), str(at), str(Path(__file__).parent)],
                          capture_output=True, text=True, timeout=300, env=dict(os.environ))
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    assert path.read_bytes() == before and io.datasets_equal(io.read_dataset(path), old)
    (left,) = _leftovers(tmp_path)  # the killed writer's partial temporary, which no reader opens
    assert left.startswith(".dataset.tmp-") and left.endswith(".h5")
    pid = int(left[len(".dataset.tmp-"):].split("-")[0])
    assert [p.name for p in io.remove_temporaries(tmp_path, pid)] == [left] and _leftovers(tmp_path) == []
    assert io.remove_temporaries(tmp_path, pid) == []


def test_temporary_names_keep_the_suffix_and_stay_in_the_folder(tmp_path):
    t = io.temporary_path(tmp_path / "fig.png", pid=123)
    assert t.parent == tmp_path and t.name.startswith(".fig.tmp-123-") and t.suffix == ".png"
    assert io.temporary_path(tmp_path / "fig.png") != io.temporary_path(tmp_path / "fig.png")
    link = tmp_path / "link.json"
    target = tmp_path / "target.json"
    target.write_text("old")
    link.symlink_to(target)
    io.atomic_write_text(link, "new")
    assert link.is_symlink() and target.read_text() == "new"


def test_figures_are_written_atomically_in_the_format_of_their_suffix(tmp_path):
    from ehsa_jax.plots._backend import plt, save

    for name, magic in (("f.png", b"\x89PNG"), ("f.pdf", b"%PDF")):
        fig, ax = plt.subplots()
        ax.plot([0, 1], [1, 0])
        save(fig, tmp_path / name, dpi=50)
        assert (tmp_path / name).read_bytes()[:4] == magic and not plt.fignum_exists(fig.number)
    before = (tmp_path / "f.png").read_bytes()
    fig, _ = plt.subplots()
    with pytest.raises(ValueError):
        save(fig, tmp_path / "f.png", dpi=50, format="no-such-format")
    assert (tmp_path / "f.png").read_bytes() == before and _leftovers(tmp_path) == []
    assert not plt.fignum_exists(fig.number)
