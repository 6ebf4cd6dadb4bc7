"""``wvn eval STUDY``: the paper's offline studies (section V-C) on the worlds and real frames.

- :mod:`~wvn.eval.studies.data`: per-segment features and labels, recorded and cached once per
  world / seed / renderer / backbone (or per RUGD frame set);
- :mod:`~wvn.eval.studies.models`: the WVN MLP and the scikit-learn baselines;
- :mod:`~wvn.eval.studies.scoring`: pixel accuracy, AUROCs, horizon line, *SELF* accuracy;
- :mod:`~wvn.eval.studies.jobs`: the independent jobs of each study;
- :mod:`~wvn.eval.studies.report`: markdown, JSON and figures in the paper's layout;
- :mod:`~wvn.eval.studies.runner`: the command (serial or over local processes).
"""
