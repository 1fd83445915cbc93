"""The flash / RAM budget of a learned policy: ``kilo-env export`` refuses a network the
ATmega328P cannot hold before it writes anything, and the estimate it judges by is the
avr-size measurement of an exported project."""

from __future__ import annotations

import pytest

from kilo_env.cli import main
from kilo_env.firmware.build import (
    FLASH_FREE,
    KILOLIB_BLANK_TEXT,
    RAM_BUDGET,
    check_network_fits,
    max_hidden_width,
    network_footprint,
    sizes,
)
from tests.firmware.conftest import N_ROBOTS, STEPS, _random_run, need_avr


def test_footprint_of_the_recipe_and_of_what_fits():
    big = network_footprint((75, 256, 256, 14))
    assert big.weight_bytes == 75 * 256 + 256 * 256 + 256 * 14
    assert big.flash_budget == FLASH_FREE - KILOLIB_BLANK_TEXT == 22_864
    assert big.flash_bytes > 4 * big.flash_budget and big.ram_bytes > RAM_BUDGET
    assert not big.fits
    width = max_hidden_width(75, 14, 2)
    assert network_footprint((75, width, width, 14)).fits
    assert not network_footprint((75, width + 1, width + 1, 14)).fits
    assert 64 <= width < 128
    assert check_network_fits((75, 64, 64, 14)).fits
    with pytest.raises(ValueError, match=rf"at most {width} units per hidden layer with 2 "
                       r"hidden layers, e\.g\. net_arch \[64, 64\]"):
        check_network_fits((75, 256, 256, 14))


def test_export_refuses_an_oversize_network_in_one_line_writing_nothing(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    run = _random_run(tmp_path / "run256", net_arch=(256, 256))
    out = tmp_path / "project"
    with pytest.raises(SystemExit) as stop:
        main(["export", "--policy", f"ppo:{run}", "--out", str(out), "--check"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("kilo-env export: error: the 256x256 network (75 inputs, 14 "
                               "outputs) does not fit the Kilobot's ATmega328P: it needs ~")
    assert "B of flash (88,320 B of int8 weights) where 22,864 B are free" in lines[0]
    assert "data + bss where 1,536 B are allowed" in lines[0]
    assert "e.g. net_arch [64, 64]" in lines[0]
    assert not out.exists()


def test_the_estimate_is_the_avr_size_measurement(ppo_project, tmp_path):
    """The shim build of the 64 x 64 project and of a 16 x 16 one: own flash and RAM as
    estimated, within 32 B (a change of the firmware's code shows up here: update
    MLP_CODE_BYTES / MLP_RAM_BYTES)."""
    need_avr()
    import kilo_env
    from kilo_env.firmware.export import export_ppo

    env = kilo_env.parallel_env(n_robots=N_ROBOTS, max_cycles=STEPS, field="radial")
    small = export_ppo(tmp_path / "p16", _random_run(tmp_path / "run16", net_arch=(16, 16)),
                       env=env)
    recipe_kind = export_ppo(tmp_path / "p64s", _random_run(
        tmp_path / "run64s", levels="relative", deploy_sampling="motion"), env=env)
    for project in (ppo_project, small, recipe_kind):
        measured = sizes(project.out)
        fp = network_footprint(project.qnet.widths(), sampled=sum(project.qnet.sampled),
                               relative=project.qnet.relative)
        assert abs(measured.own_text - fp.flash_bytes) <= 32, (fp, measured)
        assert abs(measured.robot_ram - fp.ram_bytes) <= 32, (fp, measured)
