# clevr3d: CLEVR-like objects (cube/cylinder/sphere, 2 sizes, 9 colors x matte/glossy) on a grey floor,
# 6 random cameras on the whole upper hemisphere. Arguments of blockrl.data.clevr3d.Clevr3DGenerator.
_target_: blockrl.data.clevr3d.Clevr3DGenerator
name: clevr3d
num_train: ${scale.dataset.clevr3d.num_train}
num_test: ${scale.dataset.clevr3d.num_test}
height: ${scale.dataset.image_size}
width: ${scale.dataset.image_size}
num_views: ${scale.dataset.clevr3d.num_views}
num_objects: 3
heldout_pairs: []        # attributes are independent (paper App. A.2)
half_extent: {small: 0.06, large: 0.1}
area: [0.35, 0.35]
azimuth: [-180.0, 180.0]
elevation: [30.0, 65.0]
radius: [0.9, 1.1]       # objects ~17% of the pixels, median 200 px at 64x64 (1.2-1.5 m: 9%, 107 px)
fovy: 45.0
