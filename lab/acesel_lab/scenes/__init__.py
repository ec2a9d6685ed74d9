"""Synthetic worlds with exact depth, poses and intrinsics.

    render            ray caster for textured rectangles
    textures          photographs (scikit-image) and procedural patterns, in pools
    texture_packages  images of Debian packages (pretraining only)
    synthetic         textured rooms, camera loops; `generate_scene` writes one in ACE layout
    families          the benchmark's scene families (`build_family`, `generate_family`)
    cache             family scenes on disk, generated once and reused
    pairs             multi-view room renders and exact correspondences for pretraining
"""
