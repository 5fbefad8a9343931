import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from minidreamer import viz  # noqa: E402
from minidreamer.training.replay import Replay, ReplayConfig  # noqa: E402


def frames(t=4, c=1, size=8):
    return np.random.default_rng(0).integers(0, 256, (t, c, size, size), dtype=np.uint8)


def test_to_image_layouts():
    assert viz.to_image(frames(1, 1)[0]).shape == (8, 8)
    rgb = viz.to_image(np.ones((3, 8, 8), np.float32) * 0.5)
    assert rgb.shape == (8, 8, 3) and rgb.dtype == np.uint8 and rgb[0, 0, 0] == 127
    with pytest.raises(ValueError, match=r"\(C, H, W\).*\(8, 8\)"):
        viz.to_image(np.zeros((8, 8)))


def test_frame_strip_grid():
    fig = viz.frame_strip({"real": frames(5), "imagined": frames(3)})
    assert len(fig.axes) == 2 * 5
    assert fig.axes[0].get_ylabel() == "real" and fig.axes[5].get_ylabel() == "imagined"
    plt.close(fig)


def test_animation_renders_to_html_without_ffmpeg():
    anim = viz.animate({"real": frames(3), "dream": frames(3, 3)}, captions=["a", "b", "c"])
    html = viz.as_html(anim).data
    assert "<script" in html and html.count("data:image/png;base64") == 3
    with pytest.raises(ValueError, match="same number of frames"):
        viz.animate({"a": frames(3), "b": frames(4)})


def test_learning_curve_with_baseline():
    fig = viz.learning_curve(np.arange(10), {"agent": np.arange(10.0)}, {"random": 2.0}, smooth=3)
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.lines]
    assert "agent" in labels and "random" in labels
    assert ax.lines[-1].get_ydata()[0] == 2.0
    plt.close(fig)


def test_replay_timeline_draws_one_bar_per_segment():
    r = Replay(ReplayConfig(capacity=100), streams=2)
    for t in range(30):
        r.add(is_first=np.full(2, t % 7 == 0))
    b = r.sample(6, 5, np.random.default_rng(0))
    fig = viz.replay_timeline(r.data["is_first"][:, :30], b["stream"], b["start"], 5)
    assert len(fig.axes[0].lines) == 6
    plt.close(fig)
