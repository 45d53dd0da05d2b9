import pytest

from pzh.model import build_model
from pzh.rig import load_rig


@pytest.fixture(scope="session")
def rig():
    return load_rig()


@pytest.fixture(scope="session")
def model(rig):
    return build_model(rig)


MINIMAL_RIG = """
name = "test-line"
[fluid]
density = "{rho} kg/m^3"
viscosity = "{mu} Pa*s"
bulk_modulus = "{B} Pa"
fill_pressure = "{p_i} Pa"
air_fraction = 0.0
[stack]
stiffness = "37 N/um"
free_stroke = "110 um"
rated_voltage = "150 V"
capacitance = "39 uF"
[mechanics]
rod_mass = "0.05 kg"
rod_stiffness = "1e8 N/m"
pump_piston_mass = "0.03 kg"
output_piston_mass = "0.065 kg"
[valves]
leakage = 0.0
"""


@pytest.fixture
def line_rig(tmp_path):
    """Write a rig with only reservoirs and pipes: ``line_rig(paths_toml, **fluid)``."""

    def make(paths: str, rho=860.0, mu=0.01, B=1.5e9, p_i=1e6) -> "object":
        text = MINIMAL_RIG.format(rho=rho, mu=mu, B=B, p_i=p_i) + paths
        f = tmp_path / "line.toml"
        f.write_text(text)
        return load_rig(f)

    return make
