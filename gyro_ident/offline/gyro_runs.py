"""One estimator pipeline per gyro over a stream of chunks of many gyros (offline).

What ``gyro-ident estimate`` runs over a recording: the chunks in recorded order, each
stepped through its gyro's own :func:`~gyro_ident.estimator.pipeline.step` with its own
state, exactly as ``gyro-estimator`` steps them live.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping

from gyro_ident.estimator.pipeline import (
    Chunk,
    Estimate,
    EstimatorConfig,
    GyroEstimatorState,
    initial_state,
    step,
)

__all__ = ["GyroRuns"]


class GyroRuns:
    """The pipelines of the gyros of one chunk stream.

    Parameters
    ----------
    configs
        Configuration per gyro id.
    default
        Configuration of any other gyro (None: their chunks are skipped).
    """

    def __init__(self, configs: Mapping[str, EstimatorConfig],
                 default: EstimatorConfig | None = None) -> None:
        self.configs = configs
        self.default = default
        #: Pipeline state per gyro stepped so far.
        self.states: dict[str, GyroEstimatorState] = {}
        #: Every gyro id the stream held, stepped or not.
        self.seen: set[str] = set()

    def estimates(self, chunks: Iterable[Chunk],
                  before_first: Callable[[], object] | None = None) -> Iterator[Estimate]:
        """Step every chunk of a configured gyro; yield the estimates in order.

        ``before_first`` is called once, before the first step (the input has been read
        by then: a compile notice goes after any input error).
        """
        for chunk in chunks:
            self.seen.add(chunk.gyro_id)
            cfg = self.configs.get(chunk.gyro_id, self.default)
            if cfg is None:
                continue
            if not self.states and before_first is not None:
                before_first()
            st = self.states.get(chunk.gyro_id) or initial_state(chunk.gyro_id)
            st, estimates = step(st, chunk, cfg)
            self.states[chunk.gyro_id] = st
            yield from estimates
