# Mutations of issue 24, item 16: defects the suite let pass before tests/test_montecarlo_band.py
# (escapes counted from the trial CSV, with rejected trials that fail W) and tests/test_exit_pupil.py
# (an astigmatic field's exit pupil against a closed form) were added. Run:
#   .venv/bin/python tools/mutate.py tools/mutations/report.yaml
mutations:
  - name: escape-over-all-trials
    file: surfvar/analysis/montecarlo/bandrun.py
    find: "k_esc = int(np.sum(acc & ~passed))"
    replace: "k_esc = int(np.sum(~passed))"
    tests:
      - tests/test_montecarlo_band.py::test_escapes_count_only_accepted_trials_when_rejected_ones_fail
  - name: exit-pupil-ignores-y
    file: surfvar/wavefront.py
    find: "s = np.where(wsum > 1e-30, (w1 * s1 + w2 * s2) / wsum, np.inf)"
    replace: "s = np.where(w1 > 1e-30, s1, np.inf)"
    tests:
      - tests/test_exit_pupil.py
  - name: exit-pupil-ignores-x
    file: surfvar/wavefront.py
    find: "s = np.where(wsum > 1e-30, (w1 * s1 + w2 * s2) / wsum, np.inf)"
    replace: "s = np.where(w2 > 1e-30, s2, np.inf)"
    tests:
      - tests/test_exit_pupil.py
