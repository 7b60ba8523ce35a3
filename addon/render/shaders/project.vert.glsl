void main()
{
  ndc = pos;
  gl_Position = vec4(pos, 0.0, 1.0);
}
