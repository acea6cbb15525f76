"""HDF5 output: atomic files, and the column writer's chunks compressed in a background thread."""
import h5py
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.store.writer import ColumnWriter, atomic_h5, shuffle_deflate, write


def test_column_writer_stores_every_row_readable_with_gzip_and_shuffle(tmp_path):
    rng = np.random.default_rng(3)
    cols = {"x_px": [], "frame": [], "flag": []}
    with atomic_h5(tmp_path / "c.h5") as f:
        w = ColumnWriter(f.create_group("g"), {"x_px": ("f4", "px"), "frame": ("i8", "1"), "flag": ("u1", "1")},
                         chunk=64)
        for k in range(40):
            m = int(rng.integers(0, 25))
            part = {"x_px": rng.normal(size=m) * 100, "frame": np.full(m, k - 20), "flag": rng.random(m) > 0.5}
            for name in cols:
                cols[name].append(part[name])
            w.append(**part)
            if k == 17:
                w.flush()  # a flush midway writes a partial chunk, which later rows rewrite
        w.flush()
    with h5py.File(tmp_path / "c.h5") as f:
        g = f["g"]
        assert g["x_px"].compression == "gzip" and g["x_px"].shuffle and g["x_px"].chunks == (64,)
        assert g["x_px"].attrs["units"] == "px" and g["frame"].attrs["units"] == "1"
        np.testing.assert_array_equal(g["x_px"][:], np.concatenate(cols["x_px"]).astype(np.float32))
        np.testing.assert_array_equal(g["frame"][:], np.concatenate(cols["frame"]))
        np.testing.assert_array_equal(g["flag"][:], np.concatenate(cols["flag"]).astype(np.uint8))


def test_shuffle_deflate_is_what_hdf5_stores(tmp_path):
    data = np.random.default_rng(1).normal(size=1000).astype(np.float32)
    with h5py.File(tmp_path / "d.h5", "w") as f:
        ds = f.create_dataset("x", data=data, chunks=(1000,), compression="gzip", compression_opts=1, shuffle=True)
        _, stored = ds.id.read_direct_chunk((0,))
    assert shuffle_deflate(data, 1) == stored


def test_atomic_output_is_refused_without_force_and_left_out_on_failure(tmp_path):
    out = tmp_path / "o.h5"
    with atomic_h5(out) as f:
        write(f, "a", np.arange(3), "1")
    with pytest.raises(InputError, match="exists"):
        with atomic_h5(out):
            pass
    with pytest.raises(RuntimeError):
        with atomic_h5(out, force=True) as f:
            write(f, "b", np.arange(3), "1")
            raise RuntimeError("interrupted")
    with h5py.File(out) as f:
        assert list(f) == ["a"] and f["a"].attrs["units"] == "1"
    assert [p.name for p in tmp_path.iterdir()] == ["o.h5"]


def test_write_compresses_large_datasets_unless_told_not_to(tmp_path):
    rng = np.random.default_rng(0)
    with h5py.File(tmp_path / "w.h5", "w") as f:
        counts = write(f, "counts", np.arange(10000) // 100, "1")
        noise = write(f, "noise", rng.normal(size=10000), "px", compress=False)
        small = write(f, "small", np.arange(100), "1")
        assert counts.compression == "gzip" and counts.shuffle and counts.id.get_storage_size() < 4000
        assert noise.compression is None and small.compression is None
        np.testing.assert_array_equal(noise[...], f["noise"][...])
        assert noise.attrs["units"] == "px"


def test_data_checksum_covers_values_attributes_and_shape_not_storage(tmp_path):
    from pipeline.store.writer import Stored, data_sha256

    rng = np.random.default_rng(2)
    x, names = rng.normal(size=5000), np.array(["a", "bb"], dtype=h5py.string_dtype())
    parts = (Stored("/g"), Stored("/g/sub", attrs=("k",)), Stored("/absent", optional=True))

    def make(path, **kw):
        with h5py.File(path, "w") as f:
            g = f.create_group("g")
            g.attrs["theta_deg"] = 35.0
            g.attrs["range_mm"] = np.array([1.0, 2.0])
            write(g, "x", x, "mm", **kw)
            g.create_dataset("names", data=names)
            s = g.create_group("sub")
            s.attrs["k"] = "v"
            s.attrs["ignored"] = 1
        with h5py.File(path) as f:
            return data_sha256(f, parts)

    plain = make(tmp_path / "a.h5", compress=False)
    assert plain == make(tmp_path / "b.h5") and len(plain) == 64  # gzip or not: the same values
    with h5py.File(tmp_path / "b.h5", "r+") as f:
        f["g/sub"].attrs["ignored"] = 2          # not part of the checksum
        assert data_sha256(f, parts) == plain
    edits = (lambda f: f["g"].attrs.__setitem__("theta_deg", 36.0),
             lambda f: f["g/x"].__setitem__(0, 0.0),
             lambda f: f["g/x"].attrs.__setitem__("units", "px"),
             lambda f: f["g/names"].__setitem__(1, "bc"),
             lambda f: f["g/sub"].attrs.__setitem__("k", "w"),
             lambda f: f.create_group("absent"))
    for i, edit in enumerate(edits):
        make(tmp_path / f"e{i}.h5")
        with h5py.File(tmp_path / f"e{i}.h5", "r+") as f:
            edit(f)
            assert data_sha256(f, parts) != plain, i
    with h5py.File(tmp_path / "a.h5", "r+") as f:
        del f["g/sub"]
        with pytest.raises(KeyError, match="/g/sub"):
            data_sha256(f, parts)


def test_column_writer_digests_equal_the_values_read_back(tmp_path):
    """The checksums the writer computes while writing (partial chunks, rows appended after a flush,
    a dtype conversion) are those of the values in the file, so a run need not read them back."""
    from pipeline.store.writer import ColumnWriter, Stored, data_sha256, values_sha256

    rng = np.random.default_rng(3)
    with h5py.File(tmp_path / "c.h5", "w") as f:
        w = ColumnWriter(f.create_group("t"), {"frame": ("i4", "1"), "x_px": ("f4", "px")}, chunk=1000)
        for n in (10, 2500, 0, 333):
            w.append(frame=np.arange(n), x_px=rng.normal(size=n))  # float64 in, float32 stored
        w.flush()
        w.append(frame=np.arange(7), x_px=rng.normal(size=7))
        w.flush()
        digests = w.digests()
        assert set(digests) == {"/t/frame", "/t/x_px"}
        for name, digest in digests.items():
            assert digest == values_sha256(f[name]), name
        parts = (Stored("/t"),)
        assert data_sha256(f, parts, digests) == data_sha256(f, parts)
        f["t/x_px"][5] = 1.0  # a value the writer did not write: reading back sees it
        assert data_sha256(f, parts) != data_sha256(f, parts, digests)
