"""STUB (being written): scenario API contract.

SCENARIO_NAMES: tuple[str, ...]   # 'rigid', 'vibrational', 'axisymmetric_expansion',
                                  # 'antenna_axis1', 'antenna_axis3', 'moving_mass', 'rotor'
DEFAULT_SCENARIO = 'antenna_axis3'
def make_scenario(name: str, overrides: Mapping[str, Any] | None = None) -> Scenario
class Scenario:
    name: str
    def telemetry(self, t: float) -> tuple[Inertia6, Vector3]          # t in s since start
    def estimator_parameters(self) -> dict[str, Any]                  # initial state etc.
    def sample(self, duration: float, rate: float, start_ns: int = 0) -> list[TelemetrySample]
    def truth(self, stamps_ns: Sequence[int]) -> list[StateOutput]     # high-accuracy continuous model
"""
