"""Make the image base (base.h5): render the simulated scene's base views from --config, or
read a folder of real photographs with --images."""

from __future__ import annotations

from vismem.cli.common import IMAGE_OPTIONS, Common, refuse_image_options, stage_command


@stage_command(takes=("config", *IMAGE_OPTIONS), result_key="base")
def command(common: Common) -> dict:
    from vismem.config import load_config
    from vismem.errors import BadInput
    from vismem.stages import capture_base

    if common.images_dir is not None:
        if common.config is not None:
            raise BadInput("--images and --config are exclusive: give one source of images.")
        out = capture_base.run_folder(
            common.workspace,
            common.images_dir,
            intrinsics=common.intrinsics,
            fov_deg=common.fov_deg,
            skip_bad=common.skip_bad,
            overwrite=common.overwrite,
        )
    else:
        refuse_image_options(common)
        out = capture_base.run_simulated(
            load_config(common.config), common.workspace, overwrite=common.overwrite
        )
    return capture_base.summary(out)
