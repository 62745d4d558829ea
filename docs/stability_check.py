"""How much stabilize=True changes the learned field on the demonstrated samples.

Prints the markdown table of docs/stability.md: for each data set, the default
TrajectoryModel() is fitted, and predict_velocity (stabilised) is compared with the plain
GMR (gmr_.predict) on every demonstrated sample.

Run: .venv/bin/python docs/stability_check.py
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "bench"))

from _data import spiral_demos  # noqa: E402

from gmmkvs_ros.experiments import systems  # noqa: E402
from gmmkvs_ros.learning.model import TrajectoryModel  # noqa: E402

sets = []
for s in (1,2,3):
    T,P=systems.demonstrations(s); sets.append((f"System {s} (protocol demos)",P,T))
for d in (3,6):
    P,T=spiral_demos(d,8,400,seed=d); sets.append((f"spiral d={d} (bench._data)",P,T))
print("| data | k | samples | in target ball | CLF-corrected (outside ball) | max change / max speed | median change / speed (corrected) |")
print("|---|---|---|---|---|---|---|")
for name,P,T in sets:
    m=TrajectoryModel().fit(P,T)
    X=np.concatenate(P)
    raw,lp=m.gmr_.predict(X,return_log_density=True); st=m.predict_velocity(X)
    S=m.stabilizer_
    e=X-m.target_; V=np.einsum('ij,jk,ik->i',e,S.P,e)
    ball=np.sqrt(V)<S.r_target
    ch=np.linalg.norm(st-raw,axis=1); sp=np.linalg.norm(raw,axis=1)
    corr=(~ball)&(ch>0)
    alpha=S.blend_weight(lp,V)
    assert np.all(alpha[~ball]==1.0)
    print(f"| {name} | {m.n_components_} | {len(X)} | {ball.mean():.1%} | {corr.mean():.1%} | {ch.max()/sp.max():.3f} | {np.median(ch[corr]/sp[corr]) if corr.any() else 0:.3f} |")
