# env=franka_push: the goal-conditioned Franka Panda push task (blockrl.envs.FrankaPushEnv; ECRL's numbers).
# Every key is a FrankaPushEnv argument; e.g. env.split=cg env.cameras=random:3 env.num_objects=3.
_target_: blockrl.envs.FrankaPushEnv
num_objects: 2                     # K objects (1..4)
cameras: [front, left, right]      # fixed views, or "random:N" (N hemisphere cameras drawn per episode)
image_size: ${oc.select:scale.dataset.image_size,64}  # the views an image encoder was pretrained on
split: train                       # train | id | cg | cg_same_color | ood
heldout_pairs:                     # (shape, color) pairs kept out of train/id and used by cg/cg_same_color
  - [cube, green]
  - [cube, purple]
  - [cube, brown]
  - [cylinder, red]
  - [cylinder, yellow]
  - [cylinder, gray]
  - [cone, blue]
  - [cone, cyan]
  - [cone, orange]
shapes: [cube, cylinder, cone]
seed: ${seed}
render: true                       # false: state-only env, no pixels and no GL context
segmentation: true                 # false skips the segmentation render pass (faster pixel RL)
action_scale: 0.125                # metres per unit action
control_hz: 3.0                    # ECRL's 3 Hz control
physics_timestep: 0.005            # sub-steps per control period = 1 / (control_hz * physics_timestep)
z_range: [0.02, 0.035]             # pusher tip height above the table (m)
x_range: [-0.24, 0.20]             # pusher tip workspace (m)
y_range: [-0.28, 0.28]
spawn_x: [-0.15, 0.15]             # object and goal spawn region (m)
spawn_y: [-0.2, 0.2]
min_spacing: 0.0495
success_radius: 0.04               # R (m, xy) of is_success (ECRL); the one setting training and evaluation read
horizon: null                      # episode length (steps) of training and evaluation; null: envs.task.horizon_for,
                                   # ECRL's 30/50/100 for 1/2/3 objects and 50 more per object beyond (150 for 4)
terminate_on_success: false
ee_start: [-0.21, 0.0, 0.02]       # tip start; at 2 cm (below a small object's top) 1-object push learned faster
                                   # than from 3.5 cm
moving_objects: null              # objects whose goal is away from their start (null: all); the rest stay put
moving_order: random              # which objects move: random (drawn per episode) | first (the first ones)
random_yaw: false
camera_sampler:                    # HemisphereSampler for cameras=random:N
  target: [-0.1, 0.0, 0.02]        # framed as franka3d's hemisphere (the encoders' training views)
  azimuth: [-90.0, 90.0]
  elevation: [35.0, 65.0]
  radius: [0.6, 0.8]
  fovy: 45.0
