"""STUB (being written): the estimator API contract.

class AttitudeEstimator:
    def __init__(self, config: EstimatorConfig) -> None
    def feed(self, sample: TelemetrySample) -> FeedResult
    def finish(self) -> FeedResult        # end of stream: flush outputs held by a look-ahead
    def reset(self, config: EstimatorConfig | None = None) -> None   # re-initialise at next sample
    accepted: int                          # samples accepted so far
    rejections: dict[str, int]             # reason code -> count
    loops_closed: int
    last_stamp_ns: int | None              # newest accepted stamp
    last_loop: LoopEvent | None
"""
