"""AnalysisConfig: validation on construction, a digest that moves with every setting, TOML files."""

from __future__ import annotations

import dataclasses
import math

import pytest

from pipeline.config import (
    AlignConfig,
    AnalysisConfig,
    CompareConfig,
    MotionConfig,
    RecognitionConfig,
    RepetitionConfig,
    SegmentConfig,
    TemplateConfig,
    _Config,
    load_config,
)
from pipeline.errors import ParameterError


def _leaves(cfg, prefix=()):
    """(path, value) of every scalar setting of a config, nested parts included."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, _Config):
            yield from _leaves(v, prefix + (f.name,))
        else:
            yield prefix + (f.name,), v


def _perturbed(value):
    """Another valid value of the same kind."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 0.5 if value > 0 else 0.5
    return None


def _set(cfg, path, value):
    if len(path) == 1:
        return dataclasses.replace(cfg, **{path[0]: value})
    return dataclasses.replace(cfg, **{path[0]: _set(getattr(cfg, path[0]), path[1:], value)})


@pytest.mark.parametrize("base", [AnalysisConfig(), AnalysisConfig.paper()], ids=["default", "paper"])
def test_every_numeric_setting_moves_the_digest(base):
    seen = {base.digest()}
    n = 0
    for path, value in _leaves(base):
        new = _perturbed(value)
        if new is None:
            continue
        try:
            changed = _set(base, path, new)
        except ParameterError:  # a share at its bound: move it the other way
            changed = _set(base, path, value * 0.9 if isinstance(value, float) else value - 1)
        d = changed.digest()
        assert d not in seen, f"changing {'.'.join(path)} did not change the digest"
        seen.add(d)
        n += 1
    assert n >= 50  # every threshold of recognition, alignment and comparison is in the config


def test_the_digest_is_stable_and_the_two_models_differ():
    assert AnalysisConfig().digest() == AnalysisConfig().digest()
    assert AnalysisConfig().digest() != AnalysisConfig.paper().digest()
    assert len(AnalysisConfig().digest()) == 8 and int(AnalysisConfig().digest(), 16) >= 0


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: AlignConfig(distance="Euler"), r"distance='Euler', must be one of \['euler', 'quaternion'\]"),
        (lambda: AlignConfig(sigma2=1e300), r"sigma2=1e\+300, must be a finite number > 0 and <= 1000"),
        (lambda: AlignConfig(sigma2=math.nan), r"sigma2=nan"),
        (lambda: AlignConfig(analysis_fps=0.001), r"analysis_fps=0.001, must be a finite number >= 1"),
        (lambda: AlignConfig(weights="heavy"), r"weights='heavy'"),
        (lambda: AlignConfig(weights={"LeftArm": -1.0}), r"weights\['LeftArm'\]=-1.0"),
        (lambda: AlignConfig(joints=()), r"joints=\(\), must name at least one joint"),
        (lambda: AlignConfig(cyclic="no"), r"cyclic='no', must be true or false"),
        (lambda: RecognitionConfig(rule="best"), r"rule='best'"),
        (lambda: RecognitionConfig(paper_min_share=1.5), r"paper_min_share=1.5"),
        (lambda: MotionConfig(active_share=2.0), r"active_share=2.0"),
        (lambda: MotionConfig(scale_floors={"speed": 0.1}), r"scale_floors=.*must give a floor for each of"),
        (lambda: RecognitionConfig(coverage_bins=0), r"coverage_bins=0"),
        (lambda: SegmentConfig(clear_ratio=-1.0), r"clear_ratio=-1.0, must be a finite number >= 0"),
        (lambda: SegmentConfig(limb_margin=1.5), r"limb_margin=1.5"),
        (lambda: SegmentConfig(max_rests=2.5), r"max_rests=2.5, must be an integer in \[0, 1000\]"),
        (lambda: CompareConfig(threshold_deg=0), r"threshold_deg=0, must be a finite number > 0"),
        (lambda: CompareConfig(rom_reference="peak"), r"rom_reference='peak'"),
        (lambda: RepetitionConfig(back_jump=2.0), r"back_jump=2.0"),
        (lambda: TemplateConfig(trim_rest_s=0), r"trim_rest_s=0"),
        (lambda: AnalysisConfig(model="fancy"), r"model='fancy'"),
        (lambda: dataclasses.replace(AlignConfig(), floor=1.0), r"floor=1.0, must be a finite number >= 0 and < 1"),
    ],
)
def test_configs_validate_on_construction(make, match):
    with pytest.raises(ParameterError, match=match):
        make()


def test_toml_round_trip(tmp_path):
    for cfg in (AnalysisConfig(), AnalysisConfig.paper(), AnalysisConfig(compare=CompareConfig(threshold_deg=12.5))):
        p = tmp_path / "c.toml"
        p.write_text(cfg.to_toml())
        assert load_config(p) == cfg
        assert load_config(p).digest() == cfg.digest()


def test_load_config_overrides_and_errors(tmp_path):
    p = tmp_path / "analysis.toml"
    p.write_text("[compare]\nthreshold_deg = 12.0\n[compare.repetitions]\nmin_cover = 0.4\n[alignment]\nanalysis_fps = 'none'\n")
    cfg = load_config(p)
    assert cfg.compare.threshold_deg == 12.0 and cfg.compare.repetitions.min_cover == 0.4
    assert cfg.alignment.analysis_fps is None
    assert cfg.recognition == RecognitionConfig()  # untouched parts keep their defaults
    assert load_config(None) == AnalysisConfig() and load_config(None, model="paper") == AnalysisConfig.paper()
    p.write_text("[compare]\nthresold_deg = 12.0\n")
    with pytest.raises(ParameterError, match=r"analysis.toml.*unknown setting.*'thresold_deg'"):
        load_config(p)
    p.write_text("[alignment]\nsigma2 = -1\n")
    with pytest.raises(ParameterError, match=r"analysis.toml.*sigma2=-1"):
        load_config(p)
    p.write_text("[alignment\n")
    with pytest.raises(ParameterError, match=r"analysis.toml: cannot parse config"):
        load_config(p)
    with pytest.raises(ParameterError, match=r"nowhere.toml: config file not found"):
        load_config(tmp_path / "nowhere.toml")
