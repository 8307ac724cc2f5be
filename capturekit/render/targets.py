"""The renderer's framebuffers and textures, made once per renderer and reused per image."""

from __future__ import annotations

import moderngl


class Targets:
    """Pass 1 draws into ``scene``: for the analytic anti-aliasing, single-sampled, each
    pixel's grey level into ``grey`` and (grey level, face id) into ``grey_face``; else
    with ``samples`` per pixel (0: one, no anti-aliasing), resolved into ``grey`` through
    ``resolved``. Pass 2 adds the edges' anti-aliasing to ``grey`` through
    ``resolved``. Pass 3 writes ``noisy``, the 8-bit image of the camera's size with four
    pixels per RGBA texel, from ``grey`` or from an image resampled through the lens and put
    in ``upload``."""

    def __init__(
        self,
        ctx: moderngl.Context,
        size: tuple[int, int],
        out_size: tuple[int, int],
        samples: int,
        analytic: bool,
    ):
        self.size, self.out_size = size, out_size
        self.grey = _texture(ctx, size, 1)
        self.grey_face = _texture(ctx, size, 2)
        self.upload = _texture(ctx, out_size, 1)
        if not analytic:
            self.scene = ctx.framebuffer(
                [ctx.renderbuffer(size, components=1, samples=samples, dtype="f4")],
                ctx.depth_renderbuffer(size, samples=samples),
            )
        else:
            self.scene = ctx.framebuffer([self.grey, self.grey_face], ctx.depth_renderbuffer(size))
        self.resolved = ctx.framebuffer([self.grey])
        self.noisy_texels = (-(-out_size[0] // 4), out_size[1])
        self.noisy = ctx.framebuffer(
            [ctx.renderbuffer(self.noisy_texels, components=4, dtype="u1")]
        )


def _texture(ctx: moderngl.Context, size: tuple[int, int], components: int) -> moderngl.Texture:
    tex = ctx.texture(size, components, dtype="f4")
    tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
    return tex
