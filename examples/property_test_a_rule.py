"""Property-testing your own scoring rule with adlstate.testing.

Run: python examples/property_test_a_rule.py

The rule below scores D_min against the class's 90th-percentile distance.
Hypothesis checks the invariants a scale-free rule must have, on spaces
drawn by adlstate.testing.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from adlstate import EmbeddingSpace
from adlstate import testing as adl_st


class PercentileScore:
    """D_min over the class's 90th-percentile member distance."""

    name = "percentile"
    scale_free = True

    def _scale(self, stats) -> float:
        members = stats.members()
        return float(np.percentile(np.linalg.norm(members - stats.centroid, axis=1), 90))

    def score_many(self, embeddings, distances, nearest, classes):
        scales = np.array(
            [
                self._scale(classes[int(i)]) if classes.count[i] else np.nan
                for i in range(len(classes))
            ]
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(scales[nearest] > 0, distances / scales[nearest], np.nan)

    def score_one(self, embedding, distance, stats):
        scale = self._scale(stats)
        return distance / scale if scale > 0 else float("nan")


@settings(max_examples=60, deadline=None)
@given(adl_st.labelled_embeddings(), st.integers(-4, 4), st.data())
def check_scale_and_translation(drawn, power, data):
    labels, embeddings = drawn
    query = data.draw(adl_st.embeddings(dim=embeddings.shape[1]))
    c, shift = 2.0**power, embeddings[0]
    spaces = []
    for transform in (lambda x: x, lambda x: x * c, lambda x: x + shift):
        space = EmbeddingSpace(embeddings.shape[1], rule=PercentileScore())
        space.add_many(labels, transform(embeddings))
        spaces.append(space.score(transform(query)))
    base = spaces[0]
    for other in spaces[1:]:
        if other.label == base.label and np.isfinite(base.s):
            assert np.isclose(other.s, base.s, rtol=1e-6), (base, other)


check_scale_and_translation()
print("PercentileScore is scale- and translation-invariant on every space hypothesis drew")
