void main()
{
  fragColor = vec4(0.0);
}
