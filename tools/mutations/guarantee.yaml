# Mutations of the guaranteed envelope (issue 19, "tests that catch a wrong guarantee"): the five
# defects the issue names and the ones the new code could have (margins, slope bound, adversary,
# class alone, nesting, coverage). Run:
#   .venv/bin/python tools/mutate.py tools/mutations/guarantee.yaml
mutations:
  - name: certificate-trusts-the-inner-value
    file: surfvar/analysis/guarantee/certify.py
    find: "return best.bound, best.value, (self.L @ best.y, best.a)"
    replace: "return best.value, best.value, (self.L @ best.y, best.a)"
    tests: [tests/test_guarantee.py, -k, "independent_solver or worst_errors_found"]
  - name: pair-loop-skips-the-worst-candidate
    file: surfvar/analysis/guarantee/certify.py
    find: "for q in sl_.start + np.flatnonzero(best[sl_] > level):"
    replace: "for q in (sl_.start + np.flatnonzero(best[sl_] > level))[1:]:"
    tests: [tests/test_guarantee.py, -k, "independent_solver or worst_errors_found"]
  - name: certificate-accepts-one-percent-above
    file: surfvar/analysis/guarantee/certify.py
    find: "            if pb > level:"
    replace: "            if pb > level * 1.01:"
    tests: [tests/test_guarantee.py, -k, "independent_solver or worst_errors_found"]
  - name: two-point-bound-wrong-chord-end
    file: surfvar/analysis/guarantee/certify.py
    find: "ej = np.where(gj > 0, lo_, hi_)"
    replace: "ej = np.where(gj > 0, hi_, lo_)"
    tests: [tests/test_guarantee.py, -k, two_point]
  - name: best-tilt-adds-points-above-only
    file: surfvar/analysis/guarantee/tilt.py
    find: "out = np.flatnonzero((D > h + 1e-12) | (D < lo - 1e-12))"
    replace: "out = np.flatnonzero(D > h + 1e-12)"
    tests: [tests/test_guarantee.py, -k, best_tilt_pv_equals]
  - name: real-ray-loop-lowers-without-the-excess
    file: surfvar/analysis/guarantee/envelope.py
    find: "target = target - r.real_excess - 1e-4 * threshold"
    replace: "target = target - 1e-4 * threshold"
    tests: [tests/test_guarantee.py, -k, real_ray_loop]
  - name: margins-without-the-second-order
    file: surfvar/analysis/guarantee/rays.py
    find: "down = a * s + SLOPE_SAFETY * np.maximum(-lmin, 0.0) * s * s + nonlin + OPL_ROUNDING"
    replace: "down = a * s + nonlin + OPL_ROUNDING"
    tests: [tests/test_guarantee.py, -k, margins]
  - name: margins-for-half-the-slope
    file: surfvar/analysis/guarantee/envelope.py
    find: "        return fac * radius\n"
    replace: "        return fac * radius * 0.5\n"
    tests: [tests/test_guarantee.py, -k, margins]
  - name: margins-without-the-safety-factor
    file: surfvar/analysis/guarantee/rays.py
    find: "SLOPE_SAFETY = 1.25"
    replace: "SLOPE_SAFETY = 1.0"
    tests: [tests/test_guarantee.py, -k, margins]
  - name: adversary-errors-not-made-admissible
    file: surfvar/analysis/guarantee/adversary.py
    find: "            t = min(t, float(np.min(np.clip(r, 0.0, 1.0))))"
    replace: "            t = t"
    tests: [tests/test_guarantee.py, -k, "worst_errors_found or adversary"]
  - name: class-alone-cluster-bound-without-radii
    file: surfvar/analysis/guarantee/certify.py
    find: "ub = ub + np.sqrt(np.maximum(d2, 0.0)) + r[:, None] + r[None, :]"
    replace: "ub = ub + np.sqrt(np.maximum(d2, 0.0))"
    count: 2
    tests: [tests/test_guarantee.py, -k, class_alone_is]
  - name: unbounded-five-percent-above-W
    file: surfvar/analysis/guarantee/envelope.py
    find: "unbounded = bool(np.all(quick <= target))"
    replace: "unbounded = bool(np.all(quick <= 1.05 * target))"
    tests: [tests/test_guarantee.py, -k, "unbounded_only or unbounded_band_really"]
  - name: nested-band-takes-the-narrower
    file: surfvar/analysis/guarantee/envelope.py
    find: "if containing is not None and _width(containing[0], containing[1], self.weights) > \\"
    replace: "if containing is not None and _width(containing[0], containing[1], self.weights) < \\"
    tests: [tests/test_guarantee.py, -k, "gentler or nested_band_takes"]
  - name: coverage-analysis-rays-only
    file: surfvar/analysis/tolerance.py
    find: 'dense=coverage == "dense"'
    replace: "dense=False"
    tests: [tests/test_montecarlo_band.py, -k, dense_check_set]
