"""Node parameters: one declaration per parameter (g3t_ros.settings) for the nodes, config/g3t.yaml
and the g3t map / g3t replay flags; validation; parameter files."""
from __future__ import annotations

import dataclasses

import pytest
import yaml
from conftest import REPO_ROOT

from g3t_ros.backends.choice import BackendChoice
from g3t_ros.cli import build_parser
from g3t_ros.inference.loops import LoopConfig
from g3t_ros.inference.pipeline import PipelineConfig
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.ros import params
from g3t_ros.settings import flat_values, from_flat, settings_of

SHIPPED = REPO_ROOT / "config" / "g3t.yaml"


def test_the_shipped_yaml_is_generated_from_the_declarations():
    assert SHIPPED.read_text() == params.render_yaml(), "config/g3t.yaml is stale: run g3t params --out config/g3t.yaml"
    config = yaml.safe_load(SHIPPED.read_text())
    for node, specs in params.NODE_PARAMS.items():
        values = config[node]["ros__parameters"]
        assert list(values) == [s.name for s in specs], node
        for s in specs:
            assert values[s.name] == s.default and type(values[s.name]) is type(s.default), (node, s.name)
            assert len(s.doc) > 15, f"{node}.{s.name} needs a description"


def test_node_defaults_are_the_library_defaults():
    inference = params.defaults(params.INFERENCE_PARAMS)
    assert params.config_of(PipelineConfig, inference) == PipelineConfig()
    assert params.config_of(PipelineConfig, inference).loop == LoopConfig()
    assert params.config_of(BackendChoice, inference) == BackendChoice()
    mapper = params.config_of(MapperConfig, params.defaults(params.MAPPER_PARAMS))
    # align_stride counts transported pixels: 1 x transport_stride 4 = the library's 4
    assert mapper.align_stride * inference["transport_stride"] == MapperConfig().align_stride
    assert dataclasses.replace(mapper, align_stride=MapperConfig().align_stride) == MapperConfig()


def test_every_config_field_is_a_declared_parameter():
    for cls in (BackendChoice, PipelineConfig, MapperConfig, params.InferenceNodeOptions, params.MapperNodeOptions):
        config = cls()
        assert from_flat(cls, flat_values(config)) == config
    names = [s.name for s in settings_of(PipelineConfig)]
    assert "loop_min_gap_keyframes" in names and "loop" not in names  # nested configs flattened with a prefix


def test_problems_name_every_bad_value():
    values = params.defaults(params.INFERENCE_PARAMS)
    assert params.problems(params.INFERENCE_PARAMS, values) == []
    values.update(overlap=0, backend_params="{not json", intrinsics=[-1.0, 1.0, 0.0, 0.0], loops=1, chunk_size=2.5)
    found = params.problems(params.INFERENCE_PARAMS, values)
    assert len(found) == 5, found
    assert "overlap=0 must be >= 1" in found
    assert any(f.startswith("backend_params='{not json' backend params are neither JSON nor YAML") for f in found)
    assert any("fx, fy > 0" in f for f in found)
    assert "loops=1 must be a boolean" in found
    assert "chunk_size=2.5 must be of type int, got float" in found


def test_fix_scale_takes_the_same_words_everywhere():
    assert params.defaults(params.MAPPER_PARAMS)["fix_scale"] == MapperConfig().fix_scale == "auto"
    for word, fixed in (("auto", None), ("true", True), ("false", False)):
        assert MapperConfig(fix_scale=word).fixed_scale is fixed
        assert build_parser().parse_args(["map", "seq", "--out", "o", "--fix-scale", word]).fix_scale == word
    with pytest.raises(SystemExit):
        build_parser().parse_args(["map", "seq", "--out", "o", "--fix-scale", "yes"])


def test_map_reads_the_file_the_nodes_read(tmp_path):
    """g3t map --params-file: the file's values between the defaults and the flags; the mapper
    node's align_stride is converted to full-resolution pixels."""
    from g3t_ros.cli.map import configs

    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump({
        "inference_node": {"ros__parameters": {"chunk_size": 12, "overlap": 3, "loop_min_inliers": 55,
                                               "queue_size": 5, "transport_stride": 2}},
        "/mapper_node": {"ros__parameters": {"voxel_size": 0.05, "align_stride": 3, "map_every": 4}},
        "/**": {"ros__parameters": {"use_sim_time": True}}}))
    args = build_parser().parse_args(["map", "seq", "--out", "o", "--params-file", str(path), "--overlap", "4"])
    choice, pipeline, mapper = configs(args, media=False)
    assert choice == BackendChoice()
    assert (pipeline.chunk_size, pipeline.overlap, pipeline.loop.min_inliers) == (12, 4, 55)
    assert (mapper.voxel_size, mapper.align_stride) == (0.05, 6)
    shipped = configs(build_parser().parse_args(["map", "seq", "--out", "o", "--params-file", str(SHIPPED)]), False)
    assert shipped == (BackendChoice(), PipelineConfig(), MapperConfig())


def test_parameter_files_with_unknown_names_or_bad_values_are_errors(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("inference_node:\n  ros__parameters:\n    chunk_sise: 12\n")
    with pytest.raises(params.ParameterError, match="chunk_sise"):
        params.read_params_file(path)
    path.write_text("mapper_node:\n  ros__parameters:\n    voxel_size: -1.0\n")
    from g3t_ros.cli.map import configs

    with pytest.raises(ValueError, match="voxel_size=-1.0 must be > 0"):
        configs(build_parser().parse_args(["map", "seq", "--out", "o", "--params-file", str(path)]), False)
    path.write_text("- not a mapping\n")
    with pytest.raises(params.ParameterError, match="not a ROS 2 parameter file"):
        params.read_params_file(path)


def test_replay_flags_are_node_parameters():
    from g3t_ros.cli.replay import INFERENCE_FLAGS, MAPPER_FLAGS

    args = build_parser().parse_args(["replay", "bag", "--out", "o", "--keyframe-every", "5", "--no-loops",
                                      "--align-stride", "2", "--intrinsics", "500", "500", "320", "240"])
    from g3t_ros.cli.options import given

    intrinsics = [500.0, 500.0, 320.0, 240.0]
    assert given(args, INFERENCE_FLAGS) == {"keyframe_every": 5, "loops": False, "intrinsics": intrinsics}
    assert given(args, MAPPER_FLAGS) == {"align_stride": 2}
    assert {s.name: s.default for s in MAPPER_FLAGS}["align_stride"] == 1  # the node's default, not the library's
