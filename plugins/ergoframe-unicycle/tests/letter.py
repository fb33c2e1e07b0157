"""How much a drawing looks like the letter it was asked for (shared by the tests)."""
import cv2
import numpy as np


def letter_scores(run):
    """Mean ink on the letter of target.png, in its notches and outside its box."""
    ink = cv2.imread(str(run / "drawing.png"), cv2.IMREAD_GRAYSCALE) < 128
    H, W = ink.shape
    letter = cv2.resize(cv2.imread(str(run / "target.png"), cv2.IMREAD_GRAYSCALE), (W, H),
                        interpolation=cv2.INTER_AREA) < 128
    k = max(3, W // 60) | 1  # a margin of ~1/60 of the width: strokes graze the edges
    ring = cv2.dilate(letter.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    ys, xs = np.nonzero(letter)
    box = np.zeros_like(letter)
    box[ys.min():ys.max(), xs.min():xs.max()] = True
    outside = ~cv2.dilate(box.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    return ink[letter].mean(), ink[box & ~ring].mean(), ink[outside].mean()
