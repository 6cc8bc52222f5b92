"""The paper's published figures (Zeng et al., ICRA 2023), to print beside ours.

Table I (quality: PSNR dB, Acc cm, Comp cm, C.R. at 1 / 5 / 15 cm) and Table I's lower half
(planning: N and T_query per step, T_SP s, T_GP s, path length m) for V1-V6, and Table II
(AEP, IPP) for the three scenes, as ``PAPER[scene][method] -> {figure: value}`` with the
keys of our ``metrics.json`` (``psnr``, ``accuracy_cm``, ``completion_cm``,
``completion_ratio``, ``T_SP_mean_s``, ``T_GP_s``, ``path_length_m``).  Their hardware: two
RTX 3090 GPUs.  (Table II's last two "Our" entries for Alexander are printed swapped
relative to Table I: T_GP 393 s and path 347.33 m are Table I's, used here.)
"""

_QUALITY = ("psnr", "accuracy_cm", "completion_cm", "completion_ratio")
_PLANNING = ("N_query", "T_query_s", "T_SP_mean_s", "T_GP_s", "path_length_m")

_TABLE_I = {
    "cabin": {
        "V1": ((25.69, 1.56, 1.16, 0.68), (90, 58, 241, 5109, 44.86)),
        "V2": ((26.15, 1.37, 1.07, 0.74), (141, 92, 92, 3257, 53.30)),
        "V3": ((28.67, 1.01, 1.02, 0.76), (222, 144, 144, 4932, 42.23)),
        "V4": ((26.98, 1.26, 1.06, 0.73), (83, 0.06, 1.58, 1781, 46.38)),
        "V5": ((28.65, 1.03, 1.00, 0.77), (222, 0.15, 1.53, 1199, 40.63)),
        "V6": ((28.47, 1.04, 1.01, 0.76), (222, 0.15, 1.77, 388, 40.98)),
    },
    "childroom": {
        "V1": ((24.92, 10.94, 6.33, 0.66), (104, 1021, 1723, 52340, 25.08)),
        "V2": ((26.82, 9.73, 5.86, 0.71), (92, 954, 955, 21542, 25.30)),
        "V3": ((28.82, 6.03, 4.06, 0.77), (312, 3489, 3490, 75673, 19.01)),
        "V4": ((26.21, 8.82, 5.63, 0.72), (224, 0.18, 2.20, 7865, 26.75)),
        "V5": ((28.02, 5.53, 3.92, 0.76), (312, 0.22, 1.96, 7563, 19.42)),
        "V6": ((28.28, 5.44, 3.52, 0.78), (312, 0.24, 1.94, 1366, 19.53)),
    },
    "alexander": {
        "V1": ((18.15, 27.11, 13.51, 0.62), (74, 49, 231, 6153, 430.16)),
        "V2": ((21.76, 21.14, 12.89, 0.69), (119, 75, 75, 2948, 449.82)),
        "V3": ((24.57, 15.65, 12.25, 0.72), (154, 103, 103, 4538, 409.15)),
        "V4": ((21.48, 21.36, 13.03, 0.66), (165, 0.12, 2.05, 1520, 565.31)),
        "V5": ((23.88, 18.41, 12.03, 0.72), (154, 0.10, 1.83, 1293, 411.28)),
        "V6": ((24.42, 17.70, 12.40, 0.71), (154, 0.11, 1.83, 393, 347.33)),
    },
}

# Table II: PSNR, Acc, Comp, C.R., T_GP, path length.
_TABLE_II = {
    "cabin": {"AEP": (21.45, 1.52, 1.87, 0.35, 1276, 46.23), "IPP": (18.74, 1.56, 2.03, 0.33, 447, 44.27)},
    "childroom": {"AEP": (14.72, 2.17, 12.69, 0.70, 4029, 29.56), "IPP": (9.02, 2.06, 67.16, 0.42, 1512, 24.02)},
    "alexander": {"AEP": (16.28, 20.77, 22.80, 0.45, 1319, 677.0), "IPP": (15.79, 22.18, 24.36, 0.44, 427, 368.0)},
}


def _build() -> dict:
    out: dict = {}
    for scene, rows in _TABLE_I.items():
        for method, (quality, planning) in rows.items():
            out.setdefault(scene, {})[method] = {**dict(zip(_QUALITY, quality)),
                                                 **dict(zip(_PLANNING, planning))}
    for scene, rows in _TABLE_II.items():
        for method, values in rows.items():
            out[scene][method] = dict(zip(_QUALITY + ("T_GP_s", "path_length_m"), values))
    return out


PAPER = _build()


def paper_figures(scene: str, method: str) -> dict:
    """The paper's figures for a shipped scene and method ({} when it has none)."""
    return dict(PAPER.get(scene, {}).get(method, {}))
