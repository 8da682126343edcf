kind: monte-carlo
system: golden-oap
system_sha256: e99dd9bc82741038bc45d5da525b4dd7c0a6f0f569ab7d276b06b01333ce56d6
surface: 2
analysis_inputs_hash: 221d1b0ab7ba0948
threshold_waves: 1.0
analysis_threshold_waves: 1.0
fields: 3
rays_per_field: 33
wavelength_um: 0.5
nominal_pv_waves:
  max: 0.29727308424298826
  mean: 0.21197582846828786
nominal_pv_by_reference:
  fixed:
    max: 0.29727308424298826
    mean: 0.21197582846828786
  centroid:
    max: 0.27981190592640814
    mean: 0.1929410697603847
  chief:
    max: 0.29727308424298826
    mean: 0.21197582846828786
settings:
  trials: 200
  seed: 3
  block_trials: 16
  walk_steps: 4
  jobs: 1
  scheduler: null
  reference: fixed
  executor: this process
reference: fixed
pv_definition: 'per field: max - min OPL to the field''s nominal reference sphere,
  held fixed as in the analysis (Eqs. 3-4; waves); NaN (fail) if a ray is lost'
pv_definitions:
  fixed: 'per field: max - min OPL to the field''s nominal reference sphere, held
    fixed as in the analysis (Eqs. 3-4; waves); NaN (fail) if a ray is lost'
  centroid: 'per field: max - min of the OPL to a sphere centred on the trial''s chief-ray
    image point, less its area-weighted least-squares piston and tilt over the pupil
    (surfvar trace''s ''PV centroid''; waves)'
  chief: 'per field: max - min OPL to a sphere centred on the trial''s chief-ray image
    point with the nominal exit-pupil radius (OpticStudio ''to chief''; waves)'
bands:
- band:
    lo: 0.0
    hi: 2.0
    kind: slope
    unit: urad
  key: slope_0_2
  trials: 200
  seed: 3
  stream_tag: 1302101445
  threshold_waves: 1.0
  yield_trials: 1.0
  yield_trials_interval:
  - 0.9811546736227335
  - 1.0
  yield_pairs: 1.0
  yield_pairs_interval:
  - 0.9936382989862994
  - 1.0
  passing_trials: 200
  passing_pairs: 600
  pairs: 600
  reference: fixed
  worst_pv_waves:
    min: 0.2973720972931915
    p05: 0.29797530598330013
    p25: 0.2999825051119842
    median: 0.3034475971617212
    p75: 0.307813281011704
    p90: 0.3138525455256058
    p95: 0.31865931503602946
    max: 0.3470716503670701
    mean: 0.30510968499640967
  pair_pv_waves:
    min: 0.03618084178924619
    p05: 0.04417542360783955
    p25: 0.057192357644453296
    median: 0.29106174861226464
    p75: 0.2999646276293788
    p90: 0.3058678270690507
    p95: 0.3115016185802233
    max: 0.3470716503670701
    mean: 0.21604015861006096
  by_reference:
    fixed:
      yield_trials: 1.0
      yield_trials_interval:
      - 0.9811546736227335
      - 1.0
      worst_pv_waves:
        min: 0.2973720972931915
        p05: 0.29797530598330013
        p25: 0.2999825051119842
        median: 0.3034475971617212
        p75: 0.307813281011704
        p90: 0.3138525455256058
        p95: 0.31865931503602946
        max: 0.3470716503670701
        mean: 0.30510968499640967
    centroid:
      yield_trials: 1.0
      yield_trials_interval:
      - 0.9811546736227335
      - 1.0
      worst_pv_waves:
        min: 0.279861774828305
        p05: 0.2804276656704019
        p25: 0.2818155007844325
        median: 0.28401069404537793
        p75: 0.28746885118380305
        p90: 0.29406063910357716
        p95: 0.2971361172185993
        max: 0.3402005426096366
        mean: 0.28614581190254285
    chief:
      yield_trials: 1.0
      yield_trials_interval:
      - 0.9811546736227335
      - 1.0
      worst_pv_waves:
        min: 0.29713693345456704
        p05: 0.2986299190297359
        p25: 0.30311023550666505
        median: 0.30681448379255016
        p75: 0.3109455884100498
        p90: 0.3219931687794997
        p95: 0.3281355186970813
        max: 0.3623372253969137
        mean: 0.3089794353331854
  trials_with_lost_rays: 0
  distinct_trials: 200
  sag_rms_um:
    min: 0.003049332825463673
    p05: 0.005316220980515472
    p25: 0.03175391297966395
    median: 0.060358663782318946
    p75: 0.08867799874216696
    p90: 0.10674550382469274
    p95: 0.11440201289162077
    max: 0.12701922308396488
    mean: 0.06049159209316971
  slope_urad:
    min: 0.6324692615414191
    p05: 0.736517233098583
    p25: 0.947402164276269
    median: 1.2586832803295716
    p75: 1.5917647528242151
    p90: 1.8275871272498232
    p95: 1.887552059643272
    max: 1.9746996827162218
    mean: 1.2772653584227376
  variation_rms_um: 0.25510044406577254
  envelope_worst_pv_waves: 1.301196998042542
  sampler:
    method: hit-and-run/2
    walk_steps: 4
    block_trials: 16
    slope_band_urad:
    - 0.0
    - 2.0
    slope_band_used_urad:
    - 0.0
    - 2.0
    slope_band_widened: false
    slope_upper_urad: 1.999999999999944
    slope_lower_urad: 1.9999999999999507
    envelope_half_width_um:
      min: 0.1261914667590209
      median: 0.12749781716469133
      max: 0.12912676818119723
    envelope_crossing_share: 0.0
    footprint_points: 99
  trace:
    fields: 3
    rays_per_field: 33
    model_max_sag_error_mm: 1.865174681370263e-14
    model_max_slope_error_rad: 8.326672684688674e-17
    exact_retraces: 0
    computed_trials: 208
  csv: montecarlo/slope_0_2_trials.csv
  status: complete
  traditional_sigma_90_um: 0.02043925506583521
  traditional_sigma_90_interval_um:
  - 0.019477376840159075
  - 0.025296887554886537
  variation_rms_over_sigma_90: 12.480907119368558
- band:
    lo: 0.0
    hi: .inf
    kind: slope
    unit: urad
  key: slope_0_inf
  trials: 200
  seed: 3
  stream_tag: 1722200828
  threshold_waves: 1.0
  yield_trials: 0.93
  yield_trials_interval:
  - 0.8859451911438936
  - 0.9578478281716571
  yield_pairs: 0.97
  yield_pairs_interval:
  - 0.9530792576730233
  - 0.9809407433740981
  passing_trials: 186
  passing_pairs: 582
  pairs: 600
  reference: fixed
  worst_pv_waves:
    min: 0.2985316154990869
    p05: 0.3159918926996852
    p25: 0.4247961402938927
    median: 0.617092111610873
    p75: 0.8030620403189914
    p90: 0.9599000968137261
    p95: 1.0263680000036852
    max: 1.4940872787292392
    mean: 0.6388493347816393
  pair_pv_waves:
    min: 0.04169521014318889
    p05: 0.16487212207607627
    p25: 0.34217157980265256
    median: 0.5155004092216586
    p75: 0.7067780041438709
    p90: 0.8634464067199588
    p95: 0.9467587663039012
    max: 1.4940872787292392
    mean: 0.5307185426211921
  by_reference:
    fixed:
      yield_trials: 0.93
      yield_trials_interval:
      - 0.8859451911438936
      - 0.9578478281716571
      worst_pv_waves:
        min: 0.2985316154990869
        p05: 0.3159918926996852
        p25: 0.4247961402938927
        median: 0.617092111610873
        p75: 0.8030620403189914
        p90: 0.9599000968137261
        p95: 1.0263680000036852
        max: 1.4940872787292392
        mean: 0.6388493347816393
    centroid:
      yield_trials: 0.945
      yield_trials_interval:
      - 0.9042130012276914
      - 0.9690146582965411
      worst_pv_waves:
        min: 0.2811177305943602
        p05: 0.30112604960521594
        p25: 0.41189047699674575
        median: 0.5883070989085581
        p75: 0.7556306393681211
        p90: 0.9212866795309083
        p95: 1.0175402594342131
        max: 1.5494039078589594
        mean: 0.608579679145862
    chief:
      yield_trials: 0.72
      yield_trials_interval:
      - 0.6540769541334929
      - 0.7776311022605097
      worst_pv_waves:
        min: 0.30285070909030765
        p05: 0.31896874729113733
        p25: 0.49041424600204664
        median: 0.7203641529258675
        p75: 1.0574115220265412
        p90: 1.2956416641031865
        p95: 1.4567517691773442
        max: 1.9657335395777409
        mean: 0.7923605481602181
  trials_with_lost_rays: 0
  distinct_trials: 200
  sag_rms_um:
    min: 0.02420686796448923
    p05: 0.0710494604528812
    p25: 0.12468805226514071
    median: 0.20892643583929132
    p75: 0.44628801908284543
    p90: 0.6686240913246135
    p95: 0.9482656696452015
    max: 1.6556728004696744
    mean: 0.32492274984918895
  slope_urad:
    min: 1.3494543030899824
    p05: 9.164068894252749
    p25: 35.06768439097217
    median: 91.4653286510007
    p75: 199.54395715881435
    p90: 302.7559485033486
    p95: 429.5687040421114
    max: 749.9837215776691
    mean: 137.6802257355738
  variation_rms_um: 0.25510042933397425
  envelope_worst_pv_waves: 1.301458786429066
  sampler:
    method: hit-and-run/2
    walk_steps: 4
    block_trials: 16
    slope_band_urad:
    - 0.0
    - .inf
    slope_band_used_urad:
    - 0.0
    - .inf
    slope_band_widened: false
    slope_upper_urad: 3.617571357591116
    slope_lower_urad: 3.6198466197692922
    envelope_half_width_um:
      min: 0.12619134703911836
      median: 0.12749778569534012
      max: 0.12912677342986292
    envelope_crossing_share: 0.0
    footprint_points: 99
  trace:
    fields: 3
    rays_per_field: 33
    model_max_sag_error_mm: 2.042810365310288e-14
    model_max_slope_error_rad: 5.551115123125783e-17
    exact_retraces: 0
    computed_trials: 208
  csv: montecarlo/slope_0_inf_trials.csv
  status: complete
  traditional_sigma_90_um: 0.02043925506583521
  traditional_sigma_90_interval_um:
  - 0.019477376840159075
  - 0.025296887554886537
  variation_rms_over_sigma_90: 12.48090639860852
traditional:
  terms: Noll (standard, RMS-normalized) Z5..Z37
  noll_first: 5
  noll_last: 37
  footprint:
    cx: 0.017155563165215
    cy: 49.99889941655794
    radius: 15.050375886277012
  rms_over: footprint grid (area RMS, as the band variation RMS)
  trials: 24
  seed: 3
  stream_tag: 1260968873
  threshold_waves: 1.0
  sigma_90_um: 0.02043925506583521
  sigma_90_bracket_um:
  - 0.02043925506583521
  - 0.020445418836126078
  pass_share_at_sigma_90: 0.9166666666666666
  pass_share_interval:
  - 0.741511978067893
  - 0.9768411847029567
  pass_share_above_bracket: 0.875
  sigma_90_interval_um:
  - 0.019477376840159075
  - 0.025296887554886537
  sigma_90_interval_ranks:
  - 1
  - 7
  sigma_90_interval_coverage: 0.9127774099848643
  root_rtol: 0.002
  method: bracketed root (Illinois regula falsi, bisection-safe) of the ceil(0.9 n)-th
    smallest worst-field PV = W_exp over common random shapes; sigma_90 is the bracket's
    passing end
  reference: fixed
  worst_pv_waves_at_sigma_90:
    min: 0.5314610134519171
    p05: 0.5665991506077717
    p25: 0.6448909855691909
    median: 0.7112381288720826
    p75: 0.8528459173362535
    p90: 0.9914938156384778
    p95: 1.0088665772798322
    max: 1.0430127172185166
    mean: 0.7531568784173714
  by_reference_at_sigma_90:
    fixed:
      yield_trials: 0.9166666666666666
      yield_trials_interval:
      - 0.741511978067893
      - 0.9768411847029567
      worst_pv_waves:
        min: 0.5314610134519171
        p05: 0.5665991506077717
        p25: 0.6448909855691909
        median: 0.7112381288720826
        p75: 0.8528459173362535
        p90: 0.9914938156384778
        p95: 1.0088665772798322
        max: 1.0430127172185166
        mean: 0.7531568784173714
    centroid:
      yield_trials: 0.9583333333333334
      yield_trials_interval:
      - 0.7975819352134406
      - 0.9926065438344942
      worst_pv_waves:
        min: 0.4976445283659814
        p05: 0.5234511483010351
        p25: 0.600699379077696
        median: 0.6591434502354332
        p75: 0.7842099998924823
        p90: 0.9361411124103824
        p95: 0.9727474745503172
        max: 1.0265245031177983
        mean: 0.7056908406634458
    chief:
      yield_trials: 0.20833333333333334
      yield_trials_interval:
      - 0.09244825352851857
      - 0.40470453253188665
      worst_pv_waves:
        min: 0.6622154641036104
        p05: 0.6982661997426476
        p25: 1.0739833728052872
        median: 1.2919314276587102
        p75: 1.4597432135019517
        p90: 1.6021919544300545
        p95: 1.719389579653807
        max: 1.799340154661877
        mean: 1.2482753610309298
  evaluations:
  - sigma_um: 0.018755683441736542
    pass_share: 1.0
    pass_interval:
    - 0.8620237953250198
    - 1.0
    pv90_waves: 0.9300291640101932
  - sigma_um: 0.019477376840159075
    pass_share: 1.0
    pass_interval:
    - 0.8620237953250198
    - 1.0
    pv90_waves: 0.9599772232604664
  - sigma_um: 0.019492105276861578
    pass_share: 0.9583333333333334
    pass_interval:
    - 0.7975819352134406
    - 0.9926065438344942
    pv90_waves: 0.9605884507664086
  - sigma_um: 0.02043925506583521
    pass_share: 0.9166666666666666
    pass_interval:
    - 0.741511978067893
    - 0.9768411847029567
    pv90_waves: 0.9998985483434808
  - sigma_um: 0.020445418836126078
    pass_share: 0.875
    pass_interval:
    - 0.6899611872949993
    - 0.9565566591987655
    pv90_waves: 1.0001543901125842
  - sigma_um: 0.02074744358037868
    pass_share: 0.875
    pass_interval:
    - 0.6899611872949993
    - 0.9565566591987655
    pv90_waves: 1.012690985021436
  - sigma_um: 0.025212196094813524
    pass_share: 0.75
    pass_interval:
    - 0.55100555994846
    - 0.8800063377140499
    pv90_waves: 1.198099405087305
  - sigma_um: 0.025295193725685075
    pass_share: 0.75
    pass_interval:
    - 0.55100555994846
    - 0.8800063377140499
    pv90_waves: 1.2015475355156013
  - sigma_um: 0.025296887554886537
    pass_share: 0.7083333333333334
    pass_interval:
    - 0.5083230633550337
    - 0.8508535180303913
    pv90_waves: 1.2016179059628485
  - sigma_um: 0.0253033134930673
    pass_share: 0.7083333333333334
    pass_interval:
    - 0.5083230633550337
    - 0.8508535180303913
    pv90_waves: 1.2018848736943255
  - sigma_um: 0.03584868079300883
    pass_share: 0.375
    pass_interval:
    - 0.21159367559548778
    - 0.5729003755732572
    pv90_waves: 1.6404303712533874
  computed_evaluations: 11
  csv: montecarlo/traditional_trials.csv
