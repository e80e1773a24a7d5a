# drope-generate: SUMO traffic scenes written as WOMD Scenario TFRecords.
#   drope-generate                                  # default: a small dataset in a few minutes
#   drope-generate num_scenes=8 seed=11 output_dir=/tmp/tiny
#   drope-generate output_dir=data/generated splits.train.num_scenes=1500 \
#       splits.val.num_scenes=64 splits.test.num_scenes=64
# Same config + seed -> byte-identical shards and manifest. Re-running into the same output_dir
# resumes: finished shards are skipped.
defaults:
  - _self_

output_dir: data/generated
seed: 0
# Total scenes over the splits whose num_scenes is null, shared by their fractions.
num_scenes: 384
scenes_per_shard: 128
workers: 2

splits:
  train: {num_scenes: null, fraction: 0.667}
  val: {num_scenes: null, fraction: 0.1665}
  test: {num_scenes: null, fraction: 0.1665}

network:
  _target_: drope_traj.sumo.config.NetworkConfig
  families: [grid, spider, random]
  family_weights: [0.5, 0.3, 0.2]
  # One class per two-way road: lanes per direction, speed (m/s), priority, widths (m; 0 = none).
  road_classes:
    - {lanes: 1, speed: 8.33, priority: 1, lane_width: 3.2, sidewalk_width: 2.0, bike_lane_width: 0.0, parking_width: 2.2, weight: 0.25}
    - {lanes: 1, speed: 11.11, priority: 2, lane_width: 3.3, sidewalk_width: 2.0, bike_lane_width: 1.5, parking_width: 2.2, weight: 0.2}
    - {lanes: 2, speed: 11.11, priority: 2, lane_width: 3.3, sidewalk_width: 2.0, bike_lane_width: 0.0, parking_width: 2.3, weight: 0.2}
    - {lanes: 2, speed: 13.89, priority: 3, lane_width: 3.5, sidewalk_width: 2.5, bike_lane_width: 1.5, parking_width: 0.0, weight: 0.2}
    - {lanes: 3, speed: 13.89, priority: 4, lane_width: 3.5, sidewalk_width: 2.5, bike_lane_width: 0.0, parking_width: 0.0, weight: 0.1}
    - {lanes: 2, speed: 16.67, priority: 4, lane_width: 3.6, sidewalk_width: 2.0, bike_lane_width: 0.0, parking_width: 0.0, weight: 0.05}
  # Control of junctions with more than two roads (mostly actuated signals: unsignalised
  # junctions limit the flow and gridlock at moderate demand, sumo-scenes.md §2.2).
  junction_weights: {traffic_light: 0.8, priority: 0.08, priority_stop: 0.06, allway_stop: 0.06}
  grid_junctions: [3, 6]
  grid_block_m: [80.0, 140.0]
  grid_attach_m: [0.0, 80.0]
  spider_arms: [4, 7]
  spider_circles: [2, 3]
  spider_radius_m: [70.0, 120.0]
  random_iterations: [25, 60]
  random_min_distance_m: 70.0
  random_max_distance_m: 180.0
  max_car_lane_km: 28.0
  signal_cycle_s: 90.0

demand:
  _target_: drope_traj.sumo.config.DemandConfig
  car_density: [130.0, 190.0]        # car departures / h / car-lane-km
  random_family_density_scale: 0.6   # irregular random nets jam earlier
  truck_ratio: [0.03, 0.08]          # per car departure
  bus_ratio: [0.01, 0.03]
  motorcycle_ratio: [0.03, 0.08]
  bicycle_ratio: [0.15, 0.35]
  pedestrian_ratio: [0.3, 0.7]
  parking_occupancy: [0.3, 0.7]      # share of parking-strip slots holding a parked car
  sigma: [0.3, 0.7]                  # Krauss driver imperfection
  lanechange_duration_s: [2.0, 4.0]

scenes:
  _target_: drope_traj.sumo.config.WindowConfig
  warmup_s: 300.0
  window_stride_s: 5.0               # >= 4.55: windows overlap by at most half
  sdc_separation_m: 150.0
  max_sdcs_per_window: 8
  radius_m: 100.0
  map_half_size_m: 120.0             # map crop: at least +-120 m around the SDC, grown to hold every track
  signal_radius_m: 80.0              # signal lane states for stop lines this close to the SDC
  max_tracks: 128
  max_tracks_to_predict: 8
  min_sdc_travel_m: 5.0
  min_neighbours: 15
  jam_mean_speed_mps: 2.0
  jam_stopped_share: 0.7

hydra:
  run:
    dir: ${output_dir}/.hydra-runs/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
