"""The shared flag types of `arvla`: a noise level is a finite number >= 0."""

import pytest

from arvla_jax import cli


@pytest.mark.parametrize("command", ["collect", "demo"])
def test_expert_noise_refuses_non_finite_and_negative_values(capsys, command):
    parser = cli.build_parser()
    assert parser.parse_args([command, "--expert-noise", "0"]).expert_noise == 0.0
    assert parser.parse_args([command, "--expert-noise", "0.05"]).expert_noise == 0.05
    for bad in ("nan", "inf", "-inf", "-0.1", "lots"):
        with pytest.raises(SystemExit) as exit_info:
            parser.parse_args([command, f"--expert-noise={bad}"])
        assert exit_info.value.code == 2
        assert f"argument --expert-noise: expected a finite number >= 0, got '{bad}'" in capsys.readouterr().err
