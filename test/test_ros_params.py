"""Node parameters: config/g3t.yaml, the declarations and the library defaults agree; validation."""
from __future__ import annotations

import dataclasses

import pytest
import yaml

from conftest import REPO_ROOT
from g3t_ros.ros import params

pytestmark = pytest.mark.ros


def test_yaml_lists_every_parameter_with_its_default():
    config = yaml.safe_load((REPO_ROOT / "config" / "g3t.yaml").read_text())
    for node, specs in (("inference_node", params.INFERENCE_PARAMS), ("mapper_node", params.MAPPER_PARAMS)):
        values = config[node]["ros__parameters"]
        assert list(values) == [p.name for p in specs], node
        for p in specs:
            assert values[p.name] == p.default and type(values[p.name]) is type(p.default), (node, p.name)
            assert len(p.description) > 15, f"{node}.{p.name} needs a description"


def test_defaults_are_the_libraries_defaults():
    from g3t_ros.mapping.loops import LoopConfig
    from g3t_ros.mapping.mapper import MapperConfig
    from g3t_ros.pipeline import PipelineConfig

    inf = params.defaults(params.INFERENCE_PARAMS)
    pipe = PipelineConfig()
    for name in ("chunk_size", "overlap", "keyframe_every", "keyframe_interval_s", "min_chunk_fraction", "loops",
                 "loop_chunk_size"):
        assert inf[name] == getattr(pipe, name), name
    assert inf["loop_min_gap_keyframes"] == LoopConfig().min_gap_keyframes
    assert inf["loop_similarity_threshold"] == LoopConfig().similarity_threshold
    values = params.mapper_config_values(params.defaults(params.MAPPER_PARAMS))
    library = dataclasses.asdict(MapperConfig())
    assert set(values) == set(library)
    # align_stride counts transported pixels: 1 x transport_stride 4 = the library's 4.
    assert values.pop("align_stride") * inf["transport_stride"] == library.pop("align_stride")
    assert values == library
    MapperConfig.from_dict(params.mapper_config_values(params.defaults(params.MAPPER_PARAMS)))


def test_problems_name_every_bad_value():
    values = params.defaults(params.INFERENCE_PARAMS)
    assert params.problems(params.INFERENCE_PARAMS, values) == []
    values.update(overlap=0, backend_params="{not json", intrinsics=[-1.0, 1.0, 0.0, 0.0], loops=1)
    found = params.problems(params.INFERENCE_PARAMS, values)
    assert len(found) == 4
    assert any(f.startswith("overlap=0 must be >= 1") for f in found)
    assert any(f.startswith("backend_params='{not json' is not valid JSON") for f in found)
    assert any("fx, fy > 0" in f for f in found)
    assert any(f == "loops=1 must be a boolean" for f in found)
