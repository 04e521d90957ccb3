Q: [4338483337.290269, 508394.0899212203, 618126621.3295494, 344407.76995242713, 112016543084.24518,
  2681582.7172221416, 26784609.553783514, 2662.1016979501132, 1737870988.3933582,
  25975866.064891487, 11544295807.658823, 143437260.19263285]
R: [0.0031248939362671074, 0.028123484960071672, 29.18434123775786, 0.9840110792002794,
  112.68421643519962, 3.161503319176937]
provenance:
  made_by: 'python benchmarks/samplers.py --scenarios spiral --samplers tpe --seeds
    2 --trials 800 --pruner none --objective ''{"peak_cap": 5, "failure_value": 1000,
    "weights": {"attitude": 0, "iae": 0, "energy": 0, "peak": 0, "saturation": 0}}'''
  study: spiral-tpe-0
  trial: 712
  sampler: tpe
  seed: 0
  scenarios: [spiral]
  objective:
    kind: scalar
    peak_cap: 5
    failure_value: 1000
    weights: {error: 1, attitude: 0, iae: 0, energy: 0, peak: 0, saturation: 0}
  value: 0.17143144898869067
  metrics: {x: 0.018678573674436313, y: 0.01843150603589816, z: 0.015141643951984918,
    psi: 0.00026072281342450913, energy: 40632862274.05704, peak_force: 741266.13629595,
    saturated_fraction: 0.41733333333333333}
  measured_on: '2026-12-14'
