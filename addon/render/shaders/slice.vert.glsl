void main()
{
  worldPos = pos;
  gl_Position = ViewProjectionMatrix * vec4(pos, 1.0);
}
