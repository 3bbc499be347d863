// The feedback page, reached only once the answer is stored: the tower's video plays by itself
// (muted, so browsers allow it), and the link or Enter goes on to the next picture.
(function () {
  var video = document.getElementById("outcome"), next = document.getElementById("next");
  video.addEventListener("playing", function () { document.body.dataset.playing = "1"; });
  video.addEventListener("ended", function () { document.body.dataset.ended = "1"; next.focus(); });
  document.addEventListener("keydown", function (e) {
    if (e.key === "Enter" && !e.repeat && !e.altKey && !e.ctrlKey && !e.metaKey) {
      e.preventDefault();
      next.click();
    }
  });
  document.body.dataset.ready = "1";
})();
