import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from minidreamer.dreamer.imagine import draw_dream, dream_vs_real  # noqa: E402
from minidreamer.run_folder import setup_run  # noqa: E402


@pytest.mark.parametrize("env_id, obs_shape", [("minidreamer/Catch-v0", (1, 16, 16)),
                                               ("CartPole-v1", (4,))])
def test_one_dream_beside_reality_for_frames_and_vectors(env_id, obs_shape):
    _, agent, run = setup_run(env_id, "tiny")
    state = agent.state
    dream = dream_vs_real(agent, run, seed=3, horizon=5)
    assert dream["imagined"].shape == (6, *obs_shape)
    assert 2 <= len(dream["real"]) <= 6 and dream["real"].shape[1:] == obs_shape
    for key in ("reward", "value", "cont"):
        assert dream[key].shape == (6,) and np.isfinite(dream[key]).all()
    assert ((0 <= dream["cont"]) & (dream["cont"] <= 1)).all()
    assert agent.state is state  # the acting state is left as it was
    fig, fig2 = draw_dream(dream, "one dream")
    assert len(fig.axes) >= 1 and fig2.axes[0].get_title() == "one dream"
    assert len(fig2.axes[0].lines) == 3
