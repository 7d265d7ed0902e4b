"""ISA and humid-air density against the US Standard Atmosphere 1976 table and physics.md's worked cases."""
import numpy as np
import pytest

from pipeline.physics import atmosphere

# US Standard Atmosphere 1976, geopotential altitude (physics.md table)
TABLE = [
    (0, 288.15, 101325.0, 1.22500), (1000, 281.65, 89874.6, 1.11164), (2000, 275.15, 79495.2, 1.00649),
    (3000, 268.65, 70108.5, 0.90912), (4000, 262.15, 61640.2, 0.81913), (4500, 258.90, 57728.3, 0.77677),
    (5000, 255.65, 54019.9, 0.73612), (5500, 252.40, 50506.8, 0.69711),
]


@pytest.mark.parametrize("alt, temp_k, p_pa, rho", TABLE)
def test_isa_matches_1976_table_to_0p01_percent(alt, temp_k, p_pa, rho):
    isa = atmosphere.isa(alt)
    assert abs(isa.temp_k / temp_k - 1) < 1e-4
    assert abs(isa.pressure_pa / p_pa - 1) < 1e-4
    assert abs(isa.density_kgm3 / rho - 1) < 1e-4


def test_isa_vectorised_and_scalar_agree():
    alts = np.array([a for a, *_ in TABLE], dtype=float)
    vec = atmosphere.isa(alts)
    assert vec.density_kgm3.shape == alts.shape
    for i, a in enumerate(alts):
        assert vec.density_kgm3[i] == pytest.approx(float(atmosphere.isa(a).density_kgm3), rel=1e-15)
    grid = atmosphere.isa(np.zeros((2, 3)))
    assert grid.pressure_pa.shape == (2, 3)


def test_isa_rejects_out_of_range_altitude():
    with pytest.raises(ValueError, match="alt_m"):
        atmosphere.isa([0.0, 12000.0])


def test_dry_air_density_equals_isa_density():
    isa = atmosphere.isa(np.array([0.0, 4000.0, 5500.0]))
    rho = atmosphere.air_density(isa.pressure_pa, isa.temp_k - 273.15, 0.0)
    np.testing.assert_allclose(rho, isa.density_kgm3, rtol=1e-12)


def test_humid_air_worked_example_physics_md():
    # 30 C, 80 % RH, 101325 Pa: es = 4243 Pa, rho 1.16439 -> 1.14964 (-1.27 %)
    assert float(atmosphere.saturation_vapour_pressure_pa(30.0)) == pytest.approx(4243, rel=2e-3)
    dry = float(atmosphere.air_density(101325.0, 30.0, 0.0))
    wet = float(atmosphere.air_density(101325.0, 30.0, 80.0))
    assert dry == pytest.approx(1.16439, rel=1e-4)
    assert wet == pytest.approx(1.14964, rel=2e-4)
    # 4000 m ISA (-11 C), 80 % RH: about -0.13 % (ice coefficients below 0 C)
    isa = atmosphere.isa(4000.0)
    ratio = atmosphere.air_density(isa.pressure_pa, -11.0, 80.0) / atmosphere.air_density(isa.pressure_pa, -11.0, 0.0)
    assert (1 - ratio) * 100 == pytest.approx(0.13, abs=0.02)


def test_pressure_altitude_inverts_isa():
    alts = np.linspace(-500, 8000, 18)
    back = atmosphere.pressure_altitude(atmosphere.isa(alts).pressure_pa)
    np.testing.assert_allclose(back, alts, atol=1e-6)


def test_viscosity_and_speed_of_sound_at_sea_level():
    assert float(atmosphere.dynamic_viscosity(288.15)) == pytest.approx(1.7894e-5, rel=1e-3)
    assert float(atmosphere.speed_of_sound(288.15)) == pytest.approx(340.294, rel=1e-4)
    # kinematic viscosity at 5500 m (physics.md table 2.312e-5)
    isa = atmosphere.isa(5500.0)
    assert float(atmosphere.dynamic_viscosity(isa.temp_k) / isa.density_kgm3) == pytest.approx(2.312e-5, rel=2e-3)
