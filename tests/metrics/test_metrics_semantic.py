import math

import numpy as np
import pytest
import torch

from gs4.metrics import MetricInputError, class_iou, confusion_matrix, miou


def test_confusion_matrix_matches_a_loop_and_skips_ignore():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 5, size=(7, 9))
    pred = rng.integers(0, 5, size=(7, 9))
    gt[rng.random(gt.shape) < 0.2] = 255
    conf = confusion_matrix(torch.as_tensor(pred), torch.as_tensor(gt), 5)
    ref = np.zeros((5, 5), dtype=np.int64)
    for g, p in zip(gt.ravel(), pred.ravel()):
        if g != 255:
            ref[g, p] += 1
    assert conf.dtype == torch.int64 and conf.shape == (5, 5)
    np.testing.assert_array_equal(conf.numpy(), ref)
    np.testing.assert_array_equal(confusion_matrix(pred, gt, 5).numpy(), ref)  # arrays work too


def test_miou_by_hand():
    gt = torch.tensor([0, 0, 1, 1, 255])
    pred = torch.tensor([0, 1, 1, 1, 2])  # pred at an ignored pixel does not count
    conf = confusion_matrix(pred, gt, 4)
    iou = class_iou(conf)
    assert iou[0] == 0.5 and abs(float(iou[1]) - 2 / 3) < 1e-12
    assert math.isnan(iou[2]) and math.isnan(iou[3])  # absent from both: excluded
    assert abs(miou(conf) - (0.5 + 2 / 3) / 2) < 1e-12
    # a class only predicted counts with IoU 0
    conf2 = confusion_matrix(torch.tensor([0, 3]), torch.tensor([0, 0]), 4)
    assert abs(miou(conf2) - (0.5 + 0.0) / 2) < 1e-12


def test_missed_elements_are_false_negatives():
    conf = confusion_matrix(torch.tensor([0, 1]), torch.tensor([0, 1]), 2)
    assert miou(conf) == 1.0
    assert abs(miou(conf, torch.tensor([1, 0])) - (0.5 + 1.0) / 2) < 1e-12
    assert math.isnan(miou(torch.zeros(3, 3, dtype=torch.int64)))


def test_bad_ids_are_rejected():
    with pytest.raises(MetricInputError, match="pred holds id 7"):
        confusion_matrix(torch.tensor([7]), torch.tensor([0]), 3)
    with pytest.raises(MetricInputError, match="gt holds id 4"):
        confusion_matrix(torch.tensor([0]), torch.tensor([4]), 3)
    with pytest.raises(MetricInputError, match="shape"):
        confusion_matrix(torch.tensor([0, 1]), torch.tensor([0]), 3)
    with pytest.raises(MetricInputError, match=r"\[C, C\]"):
        miou(torch.zeros(2, 3))
