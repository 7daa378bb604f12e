"""TensorBoard panels: the drawn geometry lands where hand-derived transforms and epipolar lines put it."""

import torch

from geo_transfer.run.tensorboard import PRED_COLOR, TRUE_COLOR, fundamental_panel, rigid_panel

S = 32
GRAY = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)  # mean, std: black images stay black


def _is(pixel, color):
    return all(abs(int(p) - c) < 60 for p, c in zip(pixel, color, strict=True))


def test_rigid_panel_draws_the_true_and_predicted_frames():
    batch = {"img1": torch.zeros(1, 3, S, S), "img2": torch.zeros(1, 3, S, S),
             "angle_deg": torch.tensor([0.0]), "shift_px": torch.tensor([[5.0, 0.0]])}
    pred = torch.zeros(1, 3)  # no rotation, no shift: the frame of image 1 is image 2's border
    img = rigid_panel(batch, pred, 30.0, 32.0, *GRAY, k=4)
    assert img.shape == (S, 2 * S, 3)  # image 1 beside image 2, one row for the one pair
    assert not img[:, :S].any()  # image 1 is left as it is
    assert _is(img[S // 2, S + 5], TRUE_COLOR)  # the left edge moved 5 px to the right
    assert _is(img[S // 2, S + 0], PRED_COLOR)  # the predicted (identity) frame on the border
    assert not img[S // 2, S + 15].any()


def test_fundamental_panel_draws_epipolar_lines_of_the_points():
    # Stereo with a baseline along x: F = [e]_x, e = (1, 0, 0), maps (x, y) to the horizontal line y' = y.
    F_true = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    F_pred = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, -5.0]])  # y' = y - 5
    batch = {"img1": torch.zeros(1, 3, S, S), "img2": torch.zeros(1, 3, S, S), "F": F_true[None],
             "pts1": torch.tensor([[[10.0, 20.0], [0.0, 0.0]]]), "pts_mask": torch.tensor([[True, False]])}
    img = fundamental_panel(batch, F_pred[None], *GRAY, k=1)
    assert img.shape == (S, 2 * S, 3)
    assert _is(img[20, 10], (255, 220, 0))  # the point on image 1
    assert not img[0, 0].any()  # the padded point is not drawn
    assert _is(img[20, S + 16], TRUE_COLOR) and _is(img[15, S + 16], PRED_COLOR)
    assert not img[8, S + 16].any()
