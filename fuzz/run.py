"""Coverage-guided fuzzing of one target with atheris (libFuzzer for Python).

    python fuzz/run.py TARGET CORPUS_DIR [libFuzzer flags, e.g. -max_total_time=60 or -runs=1000]

The target names are those of ``fuzz/targets.py``. sonarslam and the Python decoders it relies on (mcap,
rosbags, PyYAML) are instrumented for coverage; numpy, scipy and zstandard are C and are not. The corpus
folder is seeded from ``fuzz/seeds.py`` when it is empty. A finding (an exception that is not one of the
project's bad-input errors) stops the run, prints its traceback and leaves the input as
``crash-<sha1>`` under -artifact_prefix.
"""
from __future__ import annotations

import sys
from pathlib import Path

import atheris

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

# The compiled kernels' modules are left alone: numba compiles from bytecode, which instrumenting breaks.
KERNELS = ["sonarslam.pipeline._virtual_ring_numba", "sonarslam.gridmap._fusion_numba"]

with atheris.instrument_imports(include=["sonarslam", "mcap", "rosbags", "yaml"], exclude=KERNELS):
    import targets
    # The targets import lazily; import here what they reach, so that it is instrumented.
    import sonarslam.evaluation.relations  # noqa: F401
    import sonarslam.evaluation.sim.world  # noqa: F401
    import sonarslam.evaluation.suite_schema  # noqa: F401
    import sonarslam.pipeline.board_packet  # noqa: F401
    import sonarslam.pipeline.config  # noqa: F401
    import sonarslam.pipeline.formats.board_capture  # noqa: F401
    import sonarslam.pipeline.formats.carmen  # noqa: F401
    import sonarslam.pipeline.formats.columns  # noqa: F401
    import sonarslam.pipeline.formats.matlab  # noqa: F401
    import sonarslam.pipeline.formats.player  # noqa: F401
    import sonarslam.pipeline.formats.rosbag  # noqa: F401
    import sonarslam.pipeline.inspect_log  # noqa: F401
    import sonarslam.pipeline.mcap_io  # noqa: F401
    import sonarslam.pipeline.readers  # noqa: F401
    import sonarslam.pipeline.rings  # noqa: F401
    import sonarslam.pipeline.run  # noqa: F401
    import mcap.reader  # noqa: F401
    import mcap.stream_reader  # noqa: F401
    import rosbags.rosbag1  # noqa: F401
    import rosbags.rosbag2  # noqa: F401
    import yaml  # noqa: F401


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] not in targets.TARGETS:
        sys.exit(f"usage: run.py TARGET CORPUS_DIR [libFuzzer flags]; targets: {', '.join(targets.TARGETS)}")
    name, corpus = sys.argv[1], Path(sys.argv[2])
    corpus.mkdir(parents=True, exist_ok=True)
    if not any(corpus.iterdir()):
        import seeds
        for k, data in seeds.seeds()[name].items():
            (corpus / f"seed-{k}").write_bytes(data)

    def test_one_input(data: bytes) -> None:
        targets.run_one(name, data)

    atheris.Setup([sys.argv[0], str(corpus)] + sys.argv[3:], test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
