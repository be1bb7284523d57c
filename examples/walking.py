"""Fit the bundled walking trials and draw each joint coloured by its Viterbi state.

    python examples/walking.py [OUT.png]      # from the repository root; needs matplotlib
"""
import sys

import matplotlib

matplotlib.use("Agg")  # no display needed
import matplotlib.pyplot as plt
import numpy as np

import hmmlfm

data = hmmlfm.read_csv("examples/cmu07/walking.csv")  # 9 trials, knees and elbows in degrees
model = hmmlfm.HmmLfm(n_components=3, n_forces=3, seed=0).fit(data["Y"])
print(model.fit_report_["termination"], "after", model.fit_report_["iterations"], "iterations")
for name, Y in zip(data["names"], data["Y"]):
    print(name.split("#")[-1], "".join(map(str, model.segment(Y))))

Y, name = data["Y"][0], data["names"][0]
states = model.predict(Y)  # one state per frame (a shared boundary frame: the later segment's)
t = np.arange(len(Y)) / 120.0  # CMU mocap: 120 frames per second (a CSV carries no rate)
colours = plt.get_cmap("tab10")
fig, axes = plt.subplots(len(data["outputs"]), 1, sharex=True, figsize=(8, 6))
for d, ax in enumerate(axes):
    for k in range(model.n_states):
        ax.scatter(t[states == k], Y[states == k, d], s=4, color=colours(k), label=f"state {k}")
    ax.set_ylabel(f"{data['outputs'][d]} (°)")
axes[0].legend(loc="upper right", ncol=model.n_states, fontsize="small", markerscale=3)
axes[-1].set_xlabel("time (s)")
fig.suptitle(f"{name.split('#')[-1]}: Viterbi states of a 3-state HMM-LFM")
fig.tight_layout()
out = sys.argv[1] if len(sys.argv) > 1 else "walking_states.png"
fig.savefig(out, dpi=100)
print("figure written to", out)
