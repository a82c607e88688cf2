"""Render frames of a MuJoCo model offscreen; run as a script in its own process.

    python _render_frames.py FRAMES.npz MODEL.mjb OUT.npz

The OpenGL backend is chosen from ``MUJOCO_GL`` when ``mujoco`` is imported, so rendering runs in
a child process whose environment sets it (``egl`` on a GPU, ``osmesa`` on a CPU), whatever the
parent imported.  ``FRAMES.npz`` holds ``qpos`` (frames, nq), ``mocap_pos``, ``mocap_quat``,
``lookat`` (frames, 3), ``distance``, ``azimuth``, ``elevation``, ``width``, ``height``.  Writes
``images`` (frames, height, width, 3) uint8 to ``OUT.npz``.  On failure: one line on stderr,
exit code 3.
"""
import sys


def main(frames_path: str, model_path: str, out_path: str) -> int:
    import numpy as np

    try:
        import mujoco
    except Exception as err:  # a GL backend that cannot load fails at import
        sys.stderr.write(f"mujoco cannot start with MUJOCO_GL=... ({type(err).__name__}: {err})\n")
        return 3
    frames = np.load(frames_path)
    model = mujoco.MjModel.from_binary_path(model_path)
    data = mujoco.MjData(model)
    width, height = int(frames["width"]), int(frames["height"])
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as err:
        sys.stderr.write(f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else 'no details'}\n")
        return 3
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    images = []
    try:
        for k in range(frames["qpos"].shape[0]):
            data.qpos[:] = frames["qpos"][k]
            if model.nmocap:
                data.mocap_pos[:] = frames["mocap_pos"][k]
                data.mocap_quat[:] = frames["mocap_quat"][k]
            mujoco.mj_forward(model, data)
            camera.lookat[:] = frames["lookat"][k]
            camera.distance = float(frames["distance"])
            camera.azimuth = float(frames["azimuth"])
            camera.elevation = float(frames["elevation"])
            renderer.update_scene(data, camera=camera)
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    np.savez_compressed(out_path, images=np.stack(images))
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.stderr.write("usage: _render_frames.py FRAMES.npz MODEL.mjb OUT.npz\n")
        raise SystemExit(2)
    raise SystemExit(main(*sys.argv[1:]))
