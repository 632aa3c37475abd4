# franka3d (the paper's IsaacGym3D in MuJoCo): table + Panda + 3 objects, random hemisphere cameras.
# Every key is an argument of blockrl.data.franka3d.Franka3DGenerator (see its docstring).
_target_: blockrl.data.franka3d.Franka3DGenerator
name: franka3d
num_train: ${scale.dataset.franka3d.num_train}
num_test: ${scale.dataset.franka3d.num_test}
height: ${scale.dataset.image_size}
width: ${scale.dataset.image_size}
num_views: ${scale.dataset.franka3d.num_views}
num_objects: 3
split: train            # AttributeSampler split: train keeps the CG (shape, color) pairs out of the data
shapes: [cube, cylinder, cone]
area: [0.15, 0.2]       # object xy within +-area (metres) of the table centre: the push task's spawn region
robot_pose: actions     # actions (random EE actions with physics) | ik (static IK pose) | joints (joint noise)
num_actions: 4          # random actions from a random rest pose (robot_pose=actions)
action_scale: 0.125     # metres per unit action, as the push task
workspace_low: [-0.24, -0.28, 0.02]   # the pusher tip's box (metres)
workspace_high: [0.2, 0.28, 0.35]
joint_noise: 0.6
camera_target: [-0.1, 0.0, 0.02]  # between the spawn region and the arm; the RL fixed cameras lie inside this range
azimuth: [-90.0, 90.0]  # front hemisphere
elevation: [35.0, 65.0]
radius: [0.6, 0.8]      # objects 2.0% of the pixels, median 25 px at 64x64, robot in 97% of views (0.9-1.2 m: 1.0%, 12 px, 68%)
fovy: 45.0
fixed_views: [front, left, right]  # also store the RL cameras (2D baselines); [] to skip
