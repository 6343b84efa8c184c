<!-- A real scan: the MNI152 T1 brain template (197 x 233 x 189, 1 mm, from nilearn's
     wheel, read with nibabel), post-classified with a T1 preset: skin and grey matter
     faint, white matter opaque ivory, lit by a headlight-like directional light. -->
<scene version="3.0.0">
    <default name="spp" value="1"/>
    <default name="res" value="256"/>
    <default name="f" value="1"/>
    <default name="order" value="post"/>
    <default name="shading" value="phong"/>

    <integrator type="raycast" id="integrator">
        <string name="order" value="$order"/>
        <float name="samples_per_voxel" value="$f"/>
        <string name="shading" value="$shading"/>
        <float name="ambient" value="0.35"/>
        <float name="specular" value="0.2"/>
        <string name="tf" value="linear"/>
        <string name="tf_points" value="0.00 0.0 0.0 0.0 0.0;
                                       0.20 0.5 0.3 0.2 0.0;
                                       0.35 0.8 0.5 0.4 0.01;
                                       0.55 0.9 0.6 0.5 0.03;
                                       0.70 1.0 0.9 0.8 0.3;
                                       0.85 1.0 0.95 0.85 0.8;
                                       1.00 1.0 1.0 1.0 0.9"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="-3.2, 1.4, 1.8" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="constant">
        <rgb name="radiance" value="0.03, 0.03, 0.04"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" value="0.8, -0.4, -0.4"/>
        <rgb name="irradiance" value="1.0, 1.0, 1.0"/>
    </emitter>

    <!-- 1 mm voxels: 197 x 233 x 189 mm mapped to 1.97 x 2.33 x 1.89 world units -->
    <shape type="cube">
        <bsdf type="null"/>
        <transform name="to_world">
            <scale value="0.985, 1.165, 0.945"/>
        </transform>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/mni.vol"/>
                <!-- float32 lookups on CUDA too (its texture unit interpolates with 8-bit weights) -->
                <boolean name="accel" value="false"/>
                <transform name="to_world">
                    <scale value="2"/>
                    <translate value="-1, -1, -1"/>
                    <scale value="0.985, 1.165, 0.945"/>
                </transform>
            </volume>
        </medium>
    </shape>
</scene>
