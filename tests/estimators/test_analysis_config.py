"""`AnalysisConfig` from the analyze options and from a TOML file: precedence, bad values."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.robot import thesis_robot
from amr_tool.errors import RobotDescriptionError, UsageError
from amr_tool.estimators.analysis import AnalysisConfig, EstimatorName
from amr_tool.estimators.ekf_options import EkfOptions

ROBOT_TOML = Path(__file__).resolve().parents[2] / "datasets" / "robots" / "thesis_amr.toml"


def _toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "analysis.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_defaults_are_every_estimator_and_the_default_ekf() -> None:
    config = AnalysisConfig.from_options()
    assert config == AnalysisConfig()
    assert config.only == tuple(EstimatorName)
    assert config.ekf_options == EkfOptions()
    assert config.robot is None and config.topic_map == topics.TopicMap()
    assert not config.reference_ekf


def test_only_is_kept_in_estimator_order_whatever_the_order_given() -> None:
    config = AnalysisConfig.from_options(only=" caster,ekf ")
    assert config.only == (EstimatorName.EKF, EstimatorName.CASTER)
    assert AnalysisConfig(only=("replay", "com")).only == (  # type: ignore[arg-type]
        EstimatorName.COM,
        EstimatorName.REPLAY,
    )


@pytest.mark.parametrize("only", ["ekf,nope", ",", ["com", "Ekf"]])
def test_unknown_estimators_are_usage_errors(only: str | list[str]) -> None:
    with pytest.raises(UsageError, match="choose from ekf, com, dissipative, caster, replay"):
        AnalysisConfig.from_options(only=only)


def test_ekf_option_beats_the_geometry_options_which_beat_the_file(tmp_path: Path) -> None:
    path = _toml(tmp_path, "[ekf]\nwheel_radius_m = 0.1\nhalf_track_m = 0.2\n")
    file = AnalysisConfig.from_toml(path)
    assert (file.ekf_options.wheel_radius_m, file.ekf_options.half_track_m) == (0.1, 0.2)
    over_file = AnalysisConfig.from_options(wheel_radius_m=0.15, base=file)
    assert over_file.ekf_options.wheel_radius_m == 0.15
    assert over_file.ekf_options.half_track_m == 0.2  # not given on the command line: the file's
    over_both = AnalysisConfig.from_options(
        wheel_radius_m=0.15, ekf_options=["wheel_radius_m=0.3"], base=file
    )
    assert over_both.ekf_options.wheel_radius_m == 0.3


def test_command_line_options_replace_the_files_and_absent_ones_keep_them(tmp_path: Path) -> None:
    path = _toml(
        tmp_path,
        'only = ["com", "ekf"]\nreference_ekf = true\n'
        f'[topics]\n"{topics.IMU}" = "/imu"\n'
        "[ekf]\nencoder_slip_std_radps = 0.25\n",
    )
    file = AnalysisConfig.from_toml(path)
    assert file.only == (EstimatorName.EKF, EstimatorName.COM)
    assert file.reference_ekf and file.topic_map.actual(topics.IMU) == "/imu"
    assert file.ekf_options.encoder_slip_std_radps == 0.25
    kept = AnalysisConfig.from_options(base=file)
    assert kept == file
    topic_map = tmp_path / "map.toml"
    topic_map.write_text(f'[topics]\n"{topics.JOINT_STATES}" = "/wheels"\n')
    replaced = AnalysisConfig.from_options(only="caster", topics_file=topic_map, base=file)
    assert replaced.only == (EstimatorName.CASTER,)
    # a topic map replaces the file's whole map; it is not merged
    assert replaced.topic_map.actual(topics.IMU) == topics.IMU
    assert replaced.topic_map.actual(topics.JOINT_STATES) == "/wheels"
    assert replaced.ekf_options.encoder_slip_std_radps == 0.25 and replaced.reference_ekf


def test_the_files_robot_is_relative_to_the_file(tmp_path: Path) -> None:
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "mine.toml").write_text(ROBOT_TOML.read_text())
    config = AnalysisConfig.from_toml(_toml(tmp_path, 'robot = "robots/mine.toml"\n'))
    assert config.robot == thesis_robot()
    assert config.robot_from == str(tmp_path / "robots" / "mine.toml")
    on_command_line = AnalysisConfig.from_options(robot_file=ROBOT_TOML, base=config)
    assert on_command_line.robot_from == str(ROBOT_TOML)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("wheel_radius_m = 0.1\n", "unknown key 'wheel_radius_m'"),
        ("[output]\ndir = 'x'\n", "unknown key 'output'"),
        ("[ekf]\nno_such_option = 1\n", "Unknown EKF option 'no_such_option'"),
        ('[topics]\n"/nope" = "/x"\n', "'/nope' is not a topic amr-tool reads"),
        ('only = ["ekf", "nope"]\n', "unknown estimator nope"),
        ("only = 3\n", "only must be a list"),
        ('reference_ekf = "yes"\n', "reference_ekf must be true or false"),
        ("[ekf]\ngate_probability = 2.0\n", "gate_probability must be in (0, 1]"),
        ("[ekf]\nwheel_radius_m = -0.1\n", "wheel_radius_m must be"),
        ("[ekf]\nestimate_track_scale = 'maybe'\n", "estimate_track_scale"),
        ("[ekf]\nodom_twist_std = {a = 1}\n", "odom_twist_std"),
        ("only = [\n", "is not valid TOML"),
    ],
)
def test_bad_files_are_one_paragraph_usage_errors_naming_the_file(
    tmp_path: Path, text: str, words: str
) -> None:
    path = _toml(tmp_path, text)
    with pytest.raises(UsageError) as caught:
        AnalysisConfig.from_toml(path)
    message = caught.value.message
    assert words in message
    assert str(path) in message
    assert "\n" not in message


def test_a_missing_robot_file_names_the_robot_file(tmp_path: Path) -> None:
    with pytest.raises(RobotDescriptionError, match=r"gone\.toml"):
        AnalysisConfig.from_toml(_toml(tmp_path, 'robot = "gone.toml"\n'))


def test_ekf_option_without_a_value_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match="write KEY=VALUE"):
        AnalysisConfig.from_options(ekf_options=["encoder_slip_std_radps"])


def test_file_values_parse_as_the_command_lines_do(tmp_path: Path) -> None:
    path = _toml(
        tmp_path,
        "[ekf]\nodom_twist_std = [0.02, 0.04]\nestimate_track_scale = false\n"
        'use_odom_twist = "never"\ngyro_std_radps = 1\n',
    )
    from_file = AnalysisConfig.from_toml(path).ekf_options
    from_options = AnalysisConfig.from_options(
        ekf_options=[
            "odom_twist_std=0.02,0.04",
            "estimate_track_scale=false",
            "use_odom_twist=never",
            "gyro_std_radps=1",
        ]
    ).ekf_options
    assert from_file == from_options
    assert from_file.odom_twist_std == (0.02, 0.04) and from_file.gyro_std_radps == 1.0


def test_the_key_is_json_and_tells_configurations_apart() -> None:
    plain = AnalysisConfig()
    tuned = AnalysisConfig.from_options(ekf_options=["encoder_slip_std_radps=0.3"])
    assert json.loads(json.dumps(plain.key())) == plain.key()
    assert plain.key() == AnalysisConfig.from_options().key()
    assert plain.key() != tuned.key()
    assert plain.key() != AnalysisConfig(only=(EstimatorName.EKF,)).key()


def test_reference_align_and_urdf_from_the_file_and_the_options(
    tmp_path: Path, turtlebot3_urdf: Callable[..., str]
) -> None:
    (tmp_path / "tb3.urdf").write_text(turtlebot3_urdf())
    path = _toml(tmp_path, 'reference = "/amcl_pose"\nalign = ["se2", "none"]\nurdf = "tb3.urdf"\n')
    file = AnalysisConfig.from_toml(path)
    assert file.reference_topic == "/amcl_pose"
    assert file.alignments == ("none", "se2")  # in ALIGNMENTS order
    assert file.urdf is not None and file.urdf.wheel_radius_m == pytest.approx(0.033)
    over = AnalysisConfig.from_options(reference_topic="/gps/fix", align="origin", base=file)
    assert over.reference_topic == "/gps/fix" and over.alignments == ("origin",)
    assert over.urdf == file.urdf
    # the default key is what it was before these settings existed
    assert "reference_topic" not in AnalysisConfig().key() and "urdf" not in AnalysisConfig().key()
    assert file.key() != AnalysisConfig().key()


@pytest.mark.parametrize("align", ["sim3", ",", "se2,umeyama"])
def test_unknown_alignments_are_usage_errors(align: str) -> None:
    with pytest.raises(UsageError, match="none, origin, se2"):
        AnalysisConfig.from_options(align=align)
