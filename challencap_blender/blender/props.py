"""The add-on's settings: a PropertyGroup on the scene (what the panel edits) and the add-on
preferences (device, weights, threads), and the one function that turns them into the pure
pipeline's CaptureOptions."""
import bpy

from ..core.body import PHENOTYPES

ADDON_PACKAGE = __package__.rpartition(".")[0]  # "challencap_blender", or bl_ext.<repo>.challencap_blender


def _phenotype_prop(name: str):
    return bpy.props.FloatProperty(name=name.title(), default=0.5, min=0.0, max=1.0,
                                   description=f"anny's {name} slider (0-1) for the default body")


class CHALLENCAP_PG_settings(bpy.types.PropertyGroup):
    """What one capture needs: template, video, camera, frames, stages, energy weights."""

    template_source: bpy.props.EnumProperty(
        name="Template", default="ANNY",
        items=[("ANNY", "Default Body", "the open anny body, shaped by the phenotype sliders"),
               ("OBJECT", "Selected Mesh", "rig the chosen mesh (a scan) on the fly and capture onto it"),
               ("FILE", "Template File", "a rigged template (.npz from Rig Template / `rig`) or a scan file")])
    template_object: bpy.props.PointerProperty(name="Mesh", type=bpy.types.Object,
                                               poll=lambda self, obj: obj.type == "MESH")
    template_file: bpy.props.StringProperty(name="File", subtype="FILE_PATH")
    gender: _phenotype_prop("gender")
    age: _phenotype_prop("age")
    muscle: _phenotype_prop("muscle")
    weight: _phenotype_prop("weight")
    height: _phenotype_prop("height")
    proportions: _phenotype_prop("proportions")
    video: bpy.props.StringProperty(name="Video", subtype="FILE_PATH", description="the performance, any format OpenCV reads")
    camera_mode: bpy.props.EnumProperty(
        name="Camera", default="DEFAULT",
        items=[("DEFAULT", "Phone (60°)", "assume a phone's main camera: 60° across the longer image side"),
               ("FOV", "Field of View", "horizontal field of view of the image width"),
               ("LENS", "Focal Length", "lens focal length and sensor width, Blender's convention")])
    fov: bpy.props.FloatProperty(name="FOV", default=60.0, min=1.0, max=170.0, description="degrees, across the image width")
    focal_mm: bpy.props.FloatProperty(name="Focal Length", default=26.0, min=1.0, max=5000.0, unit="CAMERA")
    sensor_mm: bpy.props.FloatProperty(name="Sensor", default=36.0, min=1.0, max=100.0, unit="CAMERA")
    frame_start: bpy.props.IntProperty(name="Start", default=0, min=0, description="first video frame")
    frame_end: bpy.props.IntProperty(name="End", default=0, min=0, description="last video frame, exclusive (0: to the end)")
    use_hybrid: bpy.props.BoolProperty(name="HybridNet", default=True, description="refine the initial fit with HybridNet")
    use_refine: bpy.props.BoolProperty(name="Robust Optimization", default=True,
                                       description="solve the motion against keypoints and silhouettes")
    use_silhouettes: bpy.props.BoolProperty(name="Silhouettes", default=True, description="use the silhouette term")
    lambda_2d: bpy.props.FloatProperty(name="2D", default=1.0, min=0.0, description="weight of the keypoint term")
    lambda_t: bpy.props.FloatProperty(name="Temporal", default=20.0, min=0.0, description="weight of the smoothness term")
    lambda_s: bpy.props.FloatProperty(name="Silhouette", default=0.3, min=0.0, description="weight of the silhouette term")
    output_dir: bpy.props.StringProperty(name="Export To", subtype="DIR_PATH", default="//challencap",
                                         description="folder for Export (FBX, glTF, BVH)")
    # status shown by the panel while a capture runs
    status: bpy.props.StringProperty(name="Status", default="")


class CHALLENCAP_AP_preferences(bpy.types.AddonPreferences):
    """Where the capture runs and with which weights."""

    bl_idname = ADDON_PACKAGE

    device: bpy.props.EnumProperty(name="Device", default="cpu",
                                   items=[("cpu", "CPU", "run HybridNet on the CPU"),
                                          ("cuda", "CUDA", "run HybridNet on an NVIDIA GPU where torch sees one")])
    weights: bpy.props.StringProperty(name="HybridNet Weights", subtype="FILE_PATH",
                                      description="a .pt trained with `python -m challencap_blender train` (empty: the shipped one)")
    threads: bpy.props.IntProperty(name="Threads", default=0, min=0, max=256,
                                   description="CPU threads for torch (0: all)")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "device")
        layout.prop(self, "weights")
        layout.prop(self, "threads")


def preferences(context=None):
    """The add-on's preferences, or None when it runs unregistered (tests, scripts)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


def capture_options(settings, prefs=None):
    """CaptureOptions (core.pipeline) from the panel's settings and the preferences."""
    from ..core.pipeline import CaptureOptions
    from ..core.refine import RefineOptions

    if settings.template_source == "ANNY":
        template = "anny"
    elif settings.template_source == "FILE":
        if not settings.template_file:
            raise ValueError("choose a template file, or another template source")
        template = bpy.path.abspath(settings.template_file)
    else:
        template = "anny"  # the selected mesh is rigged by the operator and passed as a Template
    stages = ["init"] + (["hybrid"] if settings.use_hybrid else []) + (["refine"] if settings.use_refine else [])
    frames = None
    if settings.frame_start or settings.frame_end:
        if settings.frame_end and settings.frame_end <= settings.frame_start:
            raise ValueError(f"the frame range {settings.frame_start}:{settings.frame_end} is empty")
        frames = f"{settings.frame_start}:{settings.frame_end or ''}"
    kwargs = {}
    if settings.camera_mode == "FOV":
        kwargs["fov_deg"] = settings.fov
    elif settings.camera_mode == "LENS":
        kwargs.update(focal_mm=settings.focal_mm, sensor_mm=settings.sensor_mm)
    weights = bpy.path.abspath(prefs.weights) if prefs is not None and prefs.weights else None
    device = prefs.device if prefs is not None else "cpu"
    return CaptureOptions(template=template, frames=frames, stages=tuple(stages), weights=weights, device=device,
                          silhouettes=settings.use_silhouettes,
                          refinement=RefineOptions(lambda_2d=settings.lambda_2d, lambda_t=settings.lambda_t,
                                                   lambda_s=settings.lambda_s), **kwargs)


def phenotype(settings) -> dict:
    """The anny phenotype sliders as keyword arguments."""
    return {name: getattr(settings, name) for name in PHENOTYPES}


classes = (CHALLENCAP_PG_settings, CHALLENCAP_AP_preferences)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.challencap = bpy.props.PointerProperty(type=CHALLENCAP_PG_settings)


def unregister():
    del bpy.types.Scene.challencap
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
