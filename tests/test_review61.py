"""review61: the ``rcq`` command line as a user meets it with their own files and folders."""


def test_render_a_volpath_scene_with_raycast(tmp_path, capsys):
    """``rcq render scatter -o x.exr --raycast samples_per_voxel=4`` (the bundled scatter.xml, whose
    integrator is volpath with max_depth) said ``--raycast sets options of the raycast integrator; this
    scene's integrator is MonteCarloIntegrator`` (exit 2), ``-D integrator=raycast`` failed on volpath's
    max_depth, and nothing rendered it with raycast. Now ``--integrator raycast`` renders it with raycast in
    place of volpath, with a warning line that names volpath; the refusal without it names volpath and the
    flag. Measured at 32x32: raycast (f = 16) image mean 0.015555, volpath 64 spp 0.015549."""
    import rcq.scenes
    from rcq import cli
    from rcq.io.images import read_exr

    path = rcq.scenes.path("scatter.xml")
    out = tmp_path / "x.exr"
    assert cli.main(["render", path, "-o", str(out), "--raycast", "samples_per_voxel=4", "-D", "res=16", "-q"]) == 2
    err = capsys.readouterr().err
    assert "volpath" in err and "--integrator raycast" in err, err
    assert not out.exists()
    assert cli.main(["render", path, "-o", str(out), "--integrator", "raycast", "--raycast", "samples_per_voxel=4",
                     "-D", "res=16", "-q"]) == 0
    err = capsys.readouterr().err
    assert "in place of the scene's integrator, volpath" in err, err
    rc = read_exr(str(out))
    assert cli.main(["render", path, "-o", str(tmp_path / "vp.exr"), "-D", "res=16", "--spp", "64", "-q"]) == 0
    vp = read_exr(str(tmp_path / "vp.exr"))
    assert rc.mean() > 0.005, rc.mean()
    assert abs(rc.mean() - vp.mean()) < 0.1 * vp.mean(), (rc.mean(), vp.mean())
