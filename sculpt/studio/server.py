"""The viser web server both studio views run on: started quietly, z up, no shadows, with its URL."""

from __future__ import annotations

import contextlib
import sys

#: addresses that mean "this machine" (the URL says localhost for them)
LOCAL_HOSTS = ("0.0.0.0", "127.0.0.1", "::", "")


class ViserView:
    """Base of a view served by viser: ``self.server``, ``self.scene``, ``port``, ``url``, ``stop``."""

    def _serve(self, label: str, host: str, port: int) -> None:
        import viser

        self.host = host
        # viser prints its banner on stdout, which is for the studio's URL alone
        with contextlib.redirect_stdout(sys.stderr):
            self.server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
        self.scene = self.server.scene
        self.scene.set_up_direction("+z")
        # shadows cost most of a frame in software WebGL and say nothing about the design
        self.scene.configure_default_lights(cast_shadow=False)
        # no environment map: prefiltering it is most of the first frame in software WebGL
        self.scene.configure_environment_map(hdri=None)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = "localhost" if self.host in LOCAL_HOSTS else self.host
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        self.server.stop()
