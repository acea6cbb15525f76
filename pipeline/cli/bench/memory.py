"""Peak memory of the slice analysis against the movie's length (run in a fresh process per length).

``python -m pipeline.cli.bench.memory N`` analyses N frames (a pre-rendered loop of 100 synthetic frames)
the way ``drumflow run`` streams them: "decoded" (copied) ahead in two threads by a
:class:`pipeline.frames.readahead.Prefetcher` holding at most its budget of frames, located in the run's
threads, and prints the peak resident memory in MB.
"""
from __future__ import annotations

import resource
import subprocess
import sys


def peak_mb_of(n_frames: int) -> float:
    out = subprocess.run([sys.executable, "-m", "pipeline.cli.bench.memory", str(n_frames)], capture_output=True, text=True,
                         check=True)
    return float(out.stdout.strip().splitlines()[-1])


def _main(n: int) -> None:
    from pipeline.config.scene import scene_from_doc
    from pipeline.slice.slice_stage import analyse_slice, slice_settings
    from synthetic.slice_movie import SliceMovie, SliceRender

    from pipeline.run.scene_runner import LOCATE_THREADS, run_settings
    from pipeline.frames.reader import FrameReader
    from pipeline.frames.readahead import Prefetcher, frames_ahead

    loop = [im for im, _ in SliceMovie(SliceRender(n_frames=100, seed=11), fps=1000.0, pixel_size_mm=0.227,
                                       diameter_mm=3.0)]
    scene = scene_from_doc({"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227},
                            "beads": {"diameter_mm": 3.0}})

    class Looped(FrameReader):  # n frames, each a new array as a decoder returns
        shape, dtype = loop[0].shape, loop[0].dtype

        def __len__(self) -> int:
            return n

        def get_frame(self, i: int):
            return loop[i % 100].copy()

    source = Looped()
    with Prefetcher(source, ahead=frames_ahead(source), workers=2) as frames:
        analyse_slice(frames, loop[0].shape, run_settings(slice_settings(scene), LOCATE_THREADS))
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)


if __name__ == "__main__":
    _main(int(sys.argv[1]))
