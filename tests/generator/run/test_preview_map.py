"""The config preview's town map as a reader sees it: ten UAVs in ten colours, each labelled
inside the map and over every footprint, a legend of the classes and of each UAV's footprints."""

from __future__ import annotations

import numpy as np
import pytest

from coperception_uavs.core import config, drawing, schema
from generator.run import preview
from generator.scene.flight import prepare_flight

UAVS = 10


@pytest.fixture(scope="module")
def town_map() -> tuple[np.ndarray, list, list]:
    """(the map, the labels drawn: (text, box, the canvas's shape), the legend's entries)."""
    cfg = config.resolve("tiny", overrides=[f"swarm.num_uavs={UAVS}"])
    scene = prepare_flight(cfg, 0, config.flight_plan(cfg)[0])
    world = preview.build_scene_world(cfg, scene, scene.times_s[0])
    labels, legends = [], []
    label, with_legend = drawing.label, drawing.with_legend

    def spy_label(image, text, anchor, *args, **kwargs):
        box = label(image, text, anchor, *args, **kwargs)
        labels.append((text, box, image.shape))
        return box

    def spy_legend(image, entries, *args, **kwargs):
        legends.extend(entries)
        return with_legend(image, entries, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(drawing, "label", spy_label)
        mp.setattr(drawing, "with_legend", spy_legend)
        image = preview._town_map(world, scene, preview._palette())
    return image, labels, legends


def test_every_uav_is_labelled_inside_the_map_and_over_the_footprints(town_map) -> None:
    image, labels, _ = town_map
    assert sorted(text for text, *_ in labels) == sorted(f"UAV {k}" for k in range(UAVS))
    for text, (x0, y0, x1, y1), (height, width, _) in labels:
        assert 0 <= x0 < x1 < width and 0 <= y0 < y1 < height, text
        inside = image[y0 : y1 + 1, x0 : x1 + 1].astype(int)
        assert (inside.max(-1) - inside.min(-1) == 0).all(), text  # black on white, nothing over


def test_the_legend_names_the_classes_and_each_uav_in_its_own_colour(town_map) -> None:
    image, _, legend = town_map
    names = {e.name: e for e in legend}
    footprints = [names[f"UAV {k} footprints"] for k in range(UAVS)]
    assert len({e.rgb for e in footprints}) == UAVS and {e.kind for e in footprints} == {"line"}
    assert {"roadway", "sidewalk", "building"} <= set(names)
    for c in schema.SEMANTIC_CLASSES:
        if c.name in names:
            assert names[c.name].rgb == c.color
    assert image.shape[0] > preview._MAP_PX  # the legend below the map
