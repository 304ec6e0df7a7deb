<!-- Viewer scene for the two-finger / disk model (mujoco_menagerie style): light, floor, camera.
     The physics lives in two_finger_disk.xml; this file adds only visuals.
     View: python -m mujoco.viewer --mjcf=models/scene.xml -->
<mujoco model="two_finger_disk scene">
  <include file="two_finger_disk.xml"/>

  <statistic center="0 0 0" extent="1.5"/>

  <visual>
    <headlight diffuse="0.4 0.4 0.4" ambient="0.25 0.25 0.25" specular="0 0 0"/>
    <global azimuth="90" elevation="-70"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" width="512" height="512"
             mark="edge" markrgb="0.8 0.8 0.8"/>
    <material name="grid" texture="grid" texrepeat="4 4" texuniform="true" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 0 4" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <!-- The floor is visual only (contype/conaffinity 0), below the disk; the motion is horizontal. -->
    <geom name="floor" type="plane" size="0 0 0.05" pos="0 0 -0.1" material="grid" contype="0" conaffinity="0"/>
    <camera name="top_down" pos="0 0 4" xyaxes="1 0 0 0 1 0"/>
  </worldbody>
</mujoco>
