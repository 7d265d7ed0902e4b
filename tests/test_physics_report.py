"""The plant report stage writes its Markdown and figures (into tmp_path)."""
from pipeline.physics import PlantParams
from pipeline.reports.plant import build_report, parameter_table


def test_plant_report_writes_markdown_and_figures(tmp_path):
    md = tmp_path / "reports" / "plant.md"
    figs = tmp_path / "reports" / "figures" / "plant"
    summary = build_report(PlantParams(), md, figs)
    text = md.read_text()
    for name in ("density_vs_altitude", "hover_power_speed_vs_altitude", "motor_temperature_vs_altitude",
                 "max_thrust_vs_altitude", "table3_hover_temperature"):
        assert (figs / f"{name}.png").stat().st_size > 1000
        assert f"figures/plant/{name}.png" in text
    assert 900 <= summary["hover_sl_p_elec_w"] <= 1600
    assert 80 <= summary["table3_temp_30min_c"] <= 100
    assert summary["hover_5500_p_elec_best_w"] <= summary["hover_5500_p_elec_fixed_w"]


def test_parameter_table_lists_every_field_with_its_note():
    table = parameter_table(PlantParams())
    assert "| motor | `r20_ohm` | 0.03 | CALIBRATE" in table
    assert "| rotor | `diameter_m` | 0.8128 | 32 in [geometry]" in table
    assert table.count("\n") > 60
