<!-- rcq demo: a blobby object with a gyroid-carved core, post-classified
     with a piecewise-linear transfer function, seen against a dark sky.
     Render: rcq render scenes/demo.xml -o out/demo.exr -->
<scene version="3.0.0">
    <default name="spp" value="4"/>
    <default name="res" value="512"/>
    <default name="shading" value="none"/>
    <default name="order" value="post"/>
    <default name="interpolation" value="trilinear"/>
    <default name="f" value="2"/>
    <default name="integrator" value="raycast"/>

    <integrator type="$integrator" id="integrator">
        <float name="samples_per_voxel" value="$f"/>
        <string name="shading" value="$shading"/>
        <string name="order" value="$order"/>
        <string name="interpolation" value="$interpolation"/>
        <string name="tf" value="linear"/>
        <string name="tf_points" value="0.00 0.0 0.0 0.0 0.0;
                                       0.12 0.1 0.2 0.6 0.0;
                                       0.30 0.2 0.5 0.9 0.02;
                                       0.55 1.0 0.6 0.2 0.15;
                                       0.75 1.0 0.9 0.6 0.6;
                                       1.00 1.0 1.0 1.0 0.9"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="32"/>
        <transform name="to_world">
            <lookat origin="2.6, 1.6, 3.2" target="0, 0, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="0.02, 0.025, 0.04"/>
    </emitter>

    <!-- lights the samples when shading="phong" -->
    <emitter type="directional">
        <vector name="direction" value="-0.4, -1, -0.6"/>
        <rgb name="irradiance" value="1.0, 0.97, 0.9"/>
    </emitter>

    <shape type="cube">
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/demo.vol"/>
                <!-- float32 lookups on CUDA too (its texture unit interpolates with 8-bit weights) -->
                <boolean name="accel" value="false"/>
                <transform name="to_world">
                    <scale value="2"/>
                    <translate value="-1, -1, -1"/>
                </transform>
            </volume>
        </medium>
    </shape>
</scene>
