void main()
{
  /* Premultiplied scene-linear RGBA, written as it is: the viewport's overlay framebuffer
   * is sRGB, so the hardware blends in linear and encodes with the sRGB curve, as
   * `render --engine preview` encodes its PNG (Blender's built-in image shader would
   * decode the texture as sRGB first and show it too dark). */
  vec4 c = texture(image, uv);
  fragColor = vec4(max(c.rgb, vec3(0.0)), clamp(c.a, 0.0, 1.0));
}
